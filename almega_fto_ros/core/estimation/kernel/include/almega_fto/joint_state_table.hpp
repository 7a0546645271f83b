// The JointStates of one topic of a bag as columns, and the decode of a chunk's messages into
// them (what recording/columns.py's JointStateColumns holds; the Python reader builds the same
// from its decoded messages, the reference).
//
// Per message: its header.stamp, its log time and its layout; a layout is the name list and
// the three array sizes, numbered in the order they first appear. Each layout keeps the
// ordinals of its messages (in the topic, file order) and their values, one row each:
// position, velocity, effort side by side. The names are decoded once per layout (and per
// distinct byte region of names: the payload's names region is compared with the last one's).

#pragma once

#include <algorithm>
#include <array>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <map>
#include <string>
#include <unordered_map>
#include <utility>
#include <vector>

#include "joint_state_cdr.hpp"
#include "mcap_records.hpp"

namespace almega_fto {

struct JointStateLayout {
  std::vector<std::string> names;
  std::array<std::uint32_t, 3> counts{};   // position, velocity, effort
  std::vector<std::int64_t> rows;          // the ordinals of its messages
  std::vector<double> values;              // per message: position, velocity, effort

  std::size_t width() const { return std::size_t(counts[0]) + counts[1] + counts[2]; }
};

class JointStateTable {
 public:
  std::vector<std::int64_t> stamp_ns;
  std::vector<std::int64_t> log_ns;
  std::vector<std::int32_t> layout_of;
  std::vector<JointStateLayout> layouts;

  std::size_t size() const { return stamp_ns.size(); }

  // Append a parsed payload; false (nothing appended) when a name is not UTF-8.
  bool add(const std::uint8_t* data, const cdr::JointStateView& v, std::int64_t log_time) {
    const std::size_t region = v.names_end - v.names_at;
    const std::uint8_t* names = data + v.names_at;
    int layout = -1;
    if (last_ >= 0 && last_big_ == v.big_endian && last_counts_[0] == v.counts[0] &&
        last_counts_[1] == v.counts[1] && last_counts_[2] == v.counts[2] &&
        last_region_.size() == region && std::memcmp(last_region_.data(), names, region) == 0) {
      layout = last_;
    } else {
      std::string key(reinterpret_cast<const char*>(names), region);
      key.push_back(v.big_endian ? 'B' : 'L');
      for (std::uint32_t c : v.counts) key.append(reinterpret_cast<const char*>(&c), 4);
      auto found = by_bytes_.find(key);
      if (found != by_bytes_.end()) {
        layout = found->second;
      } else {
        std::vector<std::string> decoded;
        if (!cdr::names_of(data, v, &decoded)) return false;
        layout = layout_for(std::move(decoded), {v.counts[0], v.counts[1], v.counts[2]});
        by_bytes_.emplace(std::move(key), layout);
      }
      last_ = layout;
      last_big_ = v.big_endian;
      last_counts_ = {v.counts[0], v.counts[1], v.counts[2]};
      last_region_.assign(reinterpret_cast<const char*>(names), region);
    }
    JointStateLayout& l = layouts[layout];
    const std::size_t at = l.values.size();
    l.values.resize(at + l.width());
    double* out = l.values.data() + at;
    for (int k = 0; k < 3; ++k) {
      cdr::read_doubles(data, v.arrays_at[k], v.counts[k], v.big_endian, out);
      out += v.counts[k];
    }
    push(v.stamp_ns, log_time, layout);
    return true;
  }

  // Append a message decoded elsewhere (the Python decoders): its values side by side
  // (counts[0] positions, counts[1] velocities, counts[2] efforts).
  void add_decoded(std::int64_t stamp, std::int64_t log_time, std::vector<std::string> names,
                   const std::array<std::uint32_t, 3>& counts, const double* values) {
    const int layout = layout_for(std::move(names), counts);
    JointStateLayout& l = layouts[layout];
    l.values.insert(l.values.end(), values, values + l.width());
    push(stamp, log_time, layout);
  }

 private:
  int layout_for(std::vector<std::string> names, const std::array<std::uint32_t, 3>& counts) {
    auto key = std::make_pair(names, counts);
    auto found = by_names_.find(key);
    if (found != by_names_.end()) return found->second;
    const int layout = static_cast<int>(layouts.size());
    JointStateLayout l;
    l.names = std::move(names);
    l.counts = counts;
    layouts.push_back(std::move(l));
    by_names_.emplace(std::move(key), layout);
    return layout;
  }

  void push(std::int64_t stamp, std::int64_t log_time, int layout) {
    layouts[layout].rows.push_back(static_cast<std::int64_t>(stamp_ns.size()));
    stamp_ns.push_back(stamp);
    log_ns.push_back(log_time);
    layout_of.push_back(layout);
  }

  std::map<std::pair<std::vector<std::string>, std::array<std::uint32_t, 3>>, int> by_names_;
  std::unordered_map<std::string, int> by_bytes_;
  int last_ = -1;
  bool last_big_ = false;
  std::array<std::uint32_t, 3> last_counts_{};
  std::string last_region_;
};

// What the chunk decode does with a channel's messages.
enum class ChannelAction : std::uint8_t {
  kUndecided = 0,  // left to the caller (its first message: the caller decides)
  kSkip = 1,       // passed over (a topic not read)
  kTable = 2,      // JointState payloads decoded into a table
  kCaller = 3,     // every message left to the caller
};

// The tables of a bag's JointState topics and the decode of chunks into them.
class BagColumns {
 public:
  BagColumns() : actions_(65536, ChannelAction::kUndecided), table_of_(65536, -1) {}

  int add_table() {
    tables_.emplace_back();
    return static_cast<int>(tables_.size()) - 1;
  }
  JointStateTable& table(int i) { return tables_.at(static_cast<std::size_t>(i)); }
  int tables() const { return static_cast<int>(tables_.size()); }

  void set_channel(std::uint16_t channel, ChannelAction action, int table) {
    actions_[channel] = action;
    table_of_[channel] = action == ChannelAction::kTable ? table : -1;
  }
  // Forget every channel's action (a new file: its channel ids are its own).
  void clear_channels() {
    std::fill(actions_.begin(), actions_.end(), ChannelAction::kUndecided);
    std::fill(table_of_.begin(), table_of_.end(), -1);
  }
  ChannelAction action(std::uint16_t channel) const { return actions_[channel]; }
  int table_of(std::uint16_t channel) const { return table_of_[channel]; }

  // Decode one payload into table i; false when it is refused (joint_state_cdr.hpp).
  bool add_payload(int i, const std::uint8_t* payload, std::size_t size, std::int64_t log) {
    cdr::JointStateView v;
    return cdr::parse_joint_state(payload, size, &v) && table(i).add(payload, v, log);
  }

  // Decode the Message records of a chunk data[pos, stop) (its framing checked, pos and stop
  // record boundaries): messages of kSkip channels are passed over, those of kTable channels
  // decoded into their table. Returns the position of the first record left to the caller (a
  // record other than a Message, a message of an undecided or kCaller channel, a payload
  // refused), or stop; `decoded` is increased by the messages put into tables.
  std::size_t run(const std::uint8_t* data, std::size_t pos, std::size_t stop,
                  std::int64_t* decoded) {
    while (pos < stop) {
      const mcap::Record r = mcap::record_at(data, pos);
      if (r.opcode != mcap::kOpMessage) return pos;
      const mcap::MessageRecord m = mcap::message_of(data, r);
      const ChannelAction a = actions_[m.channel_id];
      if (a == ChannelAction::kTable) {
        if (!add_payload(table_of_[m.channel_id], m.payload, m.payload_size,
                         static_cast<std::int64_t>(m.log_time))) {
          return pos;
        }
        ++*decoded;
      } else if (a != ChannelAction::kSkip) {
        return pos;
      }
      pos = r.end;
    }
    return stop;
  }

 private:
  std::vector<ChannelAction> actions_;
  std::vector<int> table_of_;
  std::vector<JointStateTable> tables_;
};

}  // namespace almega_fto
