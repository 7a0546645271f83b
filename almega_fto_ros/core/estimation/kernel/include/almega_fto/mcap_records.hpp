// The record framing of an MCAP file's decompressed chunk (MCAP specification, "Records"):
// each record is an opcode (uint8), a content length (uint64, little endian) and the content;
// a Message record's content starts with channel_id (uint16), sequence (uint32), log_time and
// publish_time (uint64 [ns]), then the payload.
//
// The walk here is that of recording/reader.py's breakup(): the same records are refused (one
// that runs past the chunk, a Message too short for its fixed fields), so that a damaged chunk
// is left to the Python reader, which raises the reference error.

#pragma once

#include <cstddef>
#include <cstdint>
#include <vector>

namespace almega_fto {
namespace mcap {

constexpr std::uint8_t kOpSchema = 0x03;
constexpr std::uint8_t kOpChannel = 0x04;
constexpr std::uint8_t kOpMessage = 0x05;
constexpr std::size_t kRecordHeader = 9;     // opcode, length
constexpr std::size_t kMessageFields = 22;   // channel_id, sequence, log_time, publish_time

// Little-endian unsigned integer of N bytes at p (any host byte order).
template <typename T, int N = sizeof(T)>
inline T load_le(const std::uint8_t* p) {
  T x = 0;
  for (int i = N - 1; i >= 0; --i) x = static_cast<T>((x << 8) | p[i]);
  return x;
}

// One record: its opcode, where its content starts and where the record ends (byte offsets
// into the chunk's records).
struct Record {
  std::uint8_t opcode = 0;
  std::size_t body = 0;
  std::size_t end = 0;
};

// A Message record's fields; payload points into the chunk.
struct MessageRecord {
  std::uint16_t channel_id = 0;
  std::uint32_t sequence = 0;
  std::uint64_t log_time = 0;
  std::uint64_t publish_time = 0;
  const std::uint8_t* payload = nullptr;
  std::size_t payload_size = 0;
};

// The record at pos of a chunk whose framing check_framing() accepted.
inline Record record_at(const std::uint8_t* data, std::size_t pos) {
  Record r;
  r.opcode = data[pos];
  r.body = pos + kRecordHeader;
  r.end = r.body + static_cast<std::size_t>(load_le<std::uint64_t>(data + pos + 1));
  return r;
}

// The fields of a Message record r (framing checked: its content holds the fixed fields).
inline MessageRecord message_of(const std::uint8_t* data, const Record& r) {
  const std::uint8_t* b = data + r.body;
  MessageRecord m;
  m.channel_id = load_le<std::uint16_t>(b);
  m.sequence = load_le<std::uint32_t>(b + 2);
  m.log_time = load_le<std::uint64_t>(b + 6);
  m.publish_time = load_le<std::uint64_t>(b + 14);
  m.payload = b + kMessageFields;
  m.payload_size = r.end - r.body - kMessageFields;
  return m;
}

// Check the framing of a chunk's records data[0, size): true when every record lies inside
// it and every Message record holds its fixed fields. The Schema and Channel records (what
// breakup() parses besides messages) are appended to `others`, in order.
inline bool check_framing(const std::uint8_t* data, std::size_t size,
                          std::vector<Record>* others) {
  std::size_t pos = 0;
  while (pos < size) {
    if (size - pos < kRecordHeader) return false;
    const std::uint8_t opcode = data[pos];
    const std::uint64_t length = load_le<std::uint64_t>(data + pos + 1);
    const std::size_t body = pos + kRecordHeader;
    if (length > size - body) return false;
    if (opcode == kOpMessage && length < kMessageFields) return false;
    pos = body + static_cast<std::size_t>(length);
    if (opcode == kOpSchema || opcode == kOpChannel) others->push_back({opcode, body, pos});
  }
  return true;
}

}  // namespace mcap
}  // namespace almega_fto
