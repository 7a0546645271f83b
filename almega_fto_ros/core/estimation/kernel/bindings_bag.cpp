// Python bindings of the bag read (include/almega_fto/mcap_records.hpp, joint_state_cdr.hpp,
// joint_state_table.hpp): the submodule _kernel.bag. Conversions, names and docstrings only;
// recording/columns.py drives it (the file walk, the decompression, the channels).

#include <pybind11/numpy.h>
#include <pybind11/pybind11.h>
#include <pybind11/stl.h>

#include <algorithm>
#include <array>
#include <cstdint>
#include <string>
#include <utility>
#include <vector>

#include "include/almega_fto/joint_state_table.hpp"
#include "include/almega_fto/mcap_records.hpp"

namespace py = pybind11;
using namespace py::literals;
using almega_fto::BagColumns;
using almega_fto::ChannelAction;
using almega_fto::JointStateLayout;
using almega_fto::JointStateTable;

namespace {

using Array = py::array_t<double, py::array::c_style | py::array::forcecast>;

// The bytes of a buffer (bytes, bytearray, memoryview, mmap), without a copy.
std::pair<const std::uint8_t*, std::size_t> bytes_of(const py::buffer& b, py::buffer_info* info) {
  *info = b.request();
  if (info->itemsize != 1 || info->ndim != 1) {
    throw py::value_error("expected a bytes-like object of bytes");
  }
  return {static_cast<const std::uint8_t*>(info->ptr), static_cast<std::size_t>(info->size)};
}

template <typename T>
py::array_t<T> copy_of(const std::vector<T>& x) {
  py::array_t<T> a(static_cast<py::ssize_t>(x.size()));
  std::copy(x.begin(), x.end(), a.mutable_data());
  return a;
}

py::object framing(const py::buffer& data) {
  py::buffer_info info;
  auto [p, n] = bytes_of(data, &info);
  std::vector<almega_fto::mcap::Record> others;
  if (!almega_fto::mcap::check_framing(p, n, &others)) return py::none();
  py::list out;
  for (const auto& r : others) out.append(py::make_tuple(r.opcode, r.body, r.end));
  return std::move(out);
}

py::tuple run(BagColumns& bag, const py::buffer& data, std::size_t pos, std::size_t stop) {
  py::buffer_info info;
  auto [p, n] = bytes_of(data, &info);
  if (pos > stop || stop > n) throw py::value_error("run: expected pos <= stop <= len(data)");
  std::int64_t decoded = 0;
  const std::size_t at = bag.run(p, pos, stop, &decoded);
  return py::make_tuple(at, decoded);
}

bool add_payload(BagColumns& bag, int table, const py::buffer& payload, std::int64_t log) {
  py::buffer_info info;
  auto [p, n] = bytes_of(payload, &info);
  if (table < 0 || table >= bag.tables()) throw py::index_error("add_payload: no such table");
  return bag.add_payload(table, p, n, log);
}

void add_decoded(BagColumns& bag, int table, std::int64_t stamp, std::int64_t log,
                 std::vector<std::string> names, const Array& position, const Array& velocity,
                 const Array& effort) {
  if (table < 0 || table >= bag.tables()) throw py::index_error("add_decoded: no such table");
  std::array<std::uint32_t, 3> counts{};
  std::vector<double> values;
  const Array* arrays[3] = {&position, &velocity, &effort};
  for (int k = 0; k < 3; ++k) {
    if (arrays[k]->ndim() != 1) throw py::value_error("add_decoded: expected 1-D arrays");
    counts[k] = static_cast<std::uint32_t>(arrays[k]->shape(0));
    values.insert(values.end(), arrays[k]->data(), arrays[k]->data() + arrays[k]->shape(0));
  }
  bag.table(table).add_decoded(stamp, log, std::move(names), counts, values.data());
}

py::dict table_of(BagColumns& bag, int i) {
  if (i < 0 || i >= bag.tables()) throw py::index_error("table: no such table");
  const JointStateTable& t = bag.table(i);
  py::list layouts;
  for (const JointStateLayout& l : t.layouts) {
    py::tuple names(l.names.size());
    for (std::size_t k = 0; k < l.names.size(); ++k) {
      names[k] = py::str(l.names[k]);
    }
    const auto rows = static_cast<py::ssize_t>(l.rows.size());
    const auto width = static_cast<py::ssize_t>(l.width());
    py::array_t<double> values({rows, width});
    std::copy(l.values.begin(), l.values.end(), values.mutable_data());
    layouts.append(py::make_tuple(names, py::make_tuple(l.counts[0], l.counts[1], l.counts[2]),
                                  copy_of(l.rows), values));
  }
  return py::dict("stamp_ns"_a = copy_of(t.stamp_ns), "log_ns"_a = copy_of(t.log_ns),
                  "layout"_a = copy_of(t.layout_of), "layouts"_a = layouts);
}

}  // namespace

void register_bag(py::module_& m) {
  py::module_ b = m.def_submodule(
      "bag", "The bag read: an MCAP chunk's record walk and the JointState CDR decode into "
             "columns, the names decoded once per layout (recording/columns.py drives it).");
  py::enum_<ChannelAction>(b, "ChannelAction", "What BagColumns.run does with a channel.")
      .value("undecided", ChannelAction::kUndecided, "left to the caller (the default)")
      .value("skip", ChannelAction::kSkip, "its messages are passed over")
      .value("table", ChannelAction::kTable, "JointState payloads decoded into a table")
      .value("caller", ChannelAction::kCaller, "every message left to the caller");
  b.def("framing", &framing, "data"_a,
        "Check the record framing of a decompressed chunk (bytes): None when a record runs "
        "past its end or a Message record is shorter than its fixed fields (the Python "
        "reader raises there), else [(opcode, body, end)] of its Schema and Channel records "
        "(byte offsets: content start, record end).");
  py::class_<BagColumns>(b, "BagColumns",
                         "The JointState topics of a bag as tables (one per topic), filled "
                         "chunk by chunk.")
      .def(py::init<>())
      .def("add_table", &BagColumns::add_table, "Add an empty table; return its index.")
      .def("set_channel", &BagColumns::set_channel, "channel"_a, "action"_a, "table"_a = -1,
           "Say what run() does with the messages of channel (an MCAP channel id); table: "
           "the table of action 'table'.")
      .def("action", &BagColumns::action, "channel"_a, "The action of a channel.")
      .def("clear_channels", &BagColumns::clear_channels,
           "Forget every channel's action (before a new file: its channel ids are its own).")
      .def("run", &run, "data"_a, "pos"_a, "stop"_a,
           "Decode the Message records of a framed chunk (bytes) from byte pos to stop "
           "(record boundaries): 'skip' channels passed over, 'table' channels' payloads "
           "into their tables. Returns (position, decoded): the position of the first record "
           "left to the caller (another record, a message of an undecided or 'caller' "
           "channel, a payload that is not plain CDR or is malformed), or stop; decoded: the "
           "messages put into tables.")
      .def("add_payload", &add_payload, "table"_a, "payload"_a, "log_time_ns"_a,
           "Decode one plain-CDR JointState payload into a table; False (nothing added) when "
           "it is refused (not plain CDR, a field past its end, a name not UTF-8).")
      .def("add_decoded", &add_decoded, "table"_a, "stamp_ns"_a, "log_time_ns"_a, "names"_a,
           "position"_a, "velocity"_a, "effort"_a,
           "Append a JointState decoded by the Python decoders: header.stamp [ns], log time "
           "[ns], names, position [rad], velocity [rad/s], effort [N·m] (1-D arrays).")
      .def("table", &table_of, "index"_a,
           "A table's columns: {'stamp_ns': (N,) int64, 'log_ns': (N,) int64, 'layout': "
           "(N,) int32 (each message's layout), 'layouts': [(names, (n_position, "
           "n_velocity, n_effort), rows (M,) int64 (ordinals of its messages), values (M, "
           "n_position + n_velocity + n_effort) float64)] in order of first appearance}.")
      .def_property_readonly("tables", &BagColumns::tables, "The number of tables.");
}
