// The plain-CDR payload of a sensor_msgs/msg/JointState (either byte order): the header
// (stamp: int32 sec, uint32 nanosec; frame_id: string), then name (string[]), position,
// velocity and effort (float64[]). CDR aligns every primitive to its size, counted from the
// end of the 4-byte encapsulation header; a string is a uint32 length (its NUL included) and
// its bytes; a sequence a uint32 count and its elements.
//
// What is accepted and refused is exactly what recording/cdr.py's JointStateDecoder accepts
// and refuses (it raises on a field past the payload's end, a name that is not UTF-8): a
// payload refused here goes to that decoder, which says what is wrong or falls back to the
// generic decoder.

#pragma once

#include <cstddef>
#include <cstdint>
#include <cstring>
#include <string>
#include <vector>

namespace almega_fto {
namespace cdr {

constexpr std::int64_t kNanosecondsPerSecond = 1000000000;

// Where the fields of one JointState payload lie (byte offsets into it).
struct JointStateView {
  bool big_endian = false;
  std::int64_t stamp_ns = 0;              // header.stamp: sec * 1e9 + nanosec [ns]
  std::size_t frame_id_at = 0;            // header.frame_id's bytes (NUL included)
  std::uint32_t frame_id_size = 0;
  std::size_t names_at = 0;               // the name sequence: its count and its strings,
  std::size_t names_end = 0;              // [names_at, names_end): the layout's key
  std::uint32_t name_count = 0;
  std::uint32_t counts[3] = {0, 0, 0};    // position, velocity, effort
  std::size_t arrays_at[3] = {0, 0, 0};   // where their values start
};

inline std::uint32_t load_u32(const std::uint8_t* p, bool big) {
  return big ? (std::uint32_t(p[0]) << 24 | std::uint32_t(p[1]) << 16 |
                std::uint32_t(p[2]) << 8 | std::uint32_t(p[3]))
             : (std::uint32_t(p[3]) << 24 | std::uint32_t(p[2]) << 16 |
                std::uint32_t(p[1]) << 8 | std::uint32_t(p[0]));
}

// pos aligned to `size` bytes counted from byte 4 (the end of the encapsulation header).
inline std::size_t align_from_4(std::size_t pos, std::size_t size) {
  return pos + (size - (pos - 4) % size) % size;
}

// Whether the payload begins with a plain-CDR encapsulation header (0x00 0x00: big endian,
// 0x00 0x01: little endian), the one encoding read here.
inline bool is_plain_cdr(const std::uint8_t* data, std::size_t size) {
  return size >= 4 && data[0] == 0 && (data[1] == 0 || data[1] == 1);
}

// Parse the payload's layout; false when it is not plain CDR or a field runs past its end.
inline bool parse_joint_state(const std::uint8_t* data, std::size_t size, JointStateView* v) {
  if (!is_plain_cdr(data, size) || size < 16) return false;
  const bool big = data[1] == 0;
  v->big_endian = big;
  const auto sec = static_cast<std::int32_t>(load_u32(data + 4, big));
  const std::uint32_t nanosec = load_u32(data + 8, big);
  v->stamp_ns = std::int64_t(sec) * kNanosecondsPerSecond + std::int64_t(nanosec);
  v->frame_id_size = load_u32(data + 12, big);
  v->frame_id_at = 16;
  std::size_t pos = align_from_4(16 + std::size_t(v->frame_id_size), 4);
  if (pos > size || size - pos < 4) return false;
  v->names_at = pos;
  v->name_count = load_u32(data + pos, big);
  pos += 4;
  for (std::uint32_t i = 0; i < v->name_count; ++i) {
    pos = align_from_4(pos, 4);
    if (pos > size || size - pos < 4) return false;
    const std::uint32_t len = load_u32(data + pos, big);
    pos += 4 + std::size_t(len);
    if (pos > size) return false;
  }
  v->names_end = pos;
  for (int k = 0; k < 3; ++k) {
    pos = align_from_4(pos, 4);
    if (pos > size || size - pos < 4) return false;
    const std::uint32_t count = load_u32(data + pos, big);
    v->counts[k] = count;
    pos += 4;
    if (count != 0) {
      pos = align_from_4(pos, 8);
      if (pos > size || (size - pos) / 8 < count) return false;
      v->arrays_at[k] = pos;
      pos += 8 * std::size_t(count);
    } else {
      v->arrays_at[k] = pos;
    }
  }
  return true;
}

// Whether [p, p + n) is valid UTF-8 as Python's strict decoder reads it (no overlong form, no
// surrogate, nothing above U+10FFFF).
inline bool valid_utf8(const std::uint8_t* p, std::size_t n) {
  std::size_t i = 0;
  while (i < n) {
    const std::uint8_t c = p[i];
    if (c < 0x80) {
      ++i;
      continue;
    }
    int more;
    std::uint8_t lo = 0x80, hi = 0xBF;
    if (c >= 0xC2 && c <= 0xDF) {
      more = 1;
    } else if (c >= 0xE0 && c <= 0xEF) {
      more = 2;
      if (c == 0xE0) lo = 0xA0;
      if (c == 0xED) hi = 0x9F;
    } else if (c >= 0xF0 && c <= 0xF4) {
      more = 3;
      if (c == 0xF0) lo = 0x90;
      if (c == 0xF4) hi = 0x8F;
    } else {
      return false;
    }
    if (n - i - 1 < std::size_t(more)) return false;
    if (p[i + 1] < lo || p[i + 1] > hi) return false;
    for (int k = 2; k <= more; ++k) {
      if (p[i + k] < 0x80 || p[i + k] > 0xBF) return false;
    }
    i += 1 + more;
  }
  return true;
}

// The names of a parsed payload, each without its trailing NULs; false when one is not
// UTF-8 (the Python decoder raises there).
inline bool names_of(const std::uint8_t* data, const JointStateView& v,
                     std::vector<std::string>* names) {
  names->clear();
  std::size_t pos = v.names_at + 4;
  for (std::uint32_t i = 0; i < v.name_count; ++i) {
    pos = align_from_4(pos, 4);
    const std::uint32_t len = load_u32(data + pos, v.big_endian);
    pos += 4;
    std::size_t n = len;
    while (n > 0 && data[pos + n - 1] == 0) --n;
    if (!valid_utf8(data + pos, n)) return false;
    names->emplace_back(reinterpret_cast<const char*>(data + pos), n);
    pos += len;
  }
  return true;
}

// Copy `count` float64 values at `at` into out (native doubles).
inline void read_doubles(const std::uint8_t* data, std::size_t at, std::uint32_t count,
                         bool big, double* out) {
  for (std::uint32_t i = 0; i < count; ++i) {
    const std::uint8_t* p = data + at + 8 * std::size_t(i);
    std::uint64_t bits = 0;
    if (big) {
      for (int b = 0; b < 8; ++b) bits = (bits << 8) | p[b];
    } else {
      for (int b = 7; b >= 0; --b) bits = (bits << 8) | p[b];
    }
    std::memcpy(out + i, &bits, sizeof(double));
  }
}

}  // namespace cdr
}  // namespace almega_fto
