// Named float64 arrays in one file: the exchange format between bench/mpc_crocoddyl_cpp.py and
// the driver (no JSON or npz library on either side).
//
//   file   := magic "CNA1" record*
//   record := u32 name_len, name bytes, u32 ndim, u64 dims[ndim], f64 data[prod(dims)]
//
// Little-endian, as written by numpy's tobytes() on x86-64.
#pragma once

#include <cstdint>
#include <fstream>
#include <map>
#include <stdexcept>
#include <string>
#include <vector>

namespace comanip_bench {

struct NamedArray {
  std::vector<std::size_t> shape;
  std::vector<double> data;

  std::size_t size() const { return data.size(); }
  double operator[](std::size_t i) const { return data.at(i); }
};

class NamedArrays {
 public:
  static NamedArrays read(const std::string& path) {
    std::ifstream in(path, std::ios::binary);
    if (!in) throw std::runtime_error("cannot open " + path);
    char magic[4];
    in.read(magic, 4);
    if (!in || std::string(magic, 4) != "CNA1") {
      throw std::runtime_error(path + " is not a named-array file (magic CNA1)");
    }
    NamedArrays out;
    while (true) {
      std::uint32_t len = 0;
      in.read(reinterpret_cast<char*>(&len), sizeof(len));
      if (in.eof()) break;
      std::string name(len, '\0');
      in.read(&name[0], len);
      std::uint32_t ndim = 0;
      in.read(reinterpret_cast<char*>(&ndim), sizeof(ndim));
      NamedArray a;
      std::size_t n = 1;
      for (std::uint32_t i = 0; i < ndim; ++i) {
        std::uint64_t d = 0;
        in.read(reinterpret_cast<char*>(&d), sizeof(d));
        a.shape.push_back(static_cast<std::size_t>(d));
        n *= static_cast<std::size_t>(d);
      }
      a.data.resize(n);
      in.read(reinterpret_cast<char*>(a.data.data()), static_cast<std::streamsize>(n * 8));
      if (!in) throw std::runtime_error(path + ": truncated record " + name);
      out.arrays_[name] = std::move(a);
    }
    return out;
  }

  bool has(const std::string& name) const { return arrays_.count(name) > 0; }

  const NamedArray& get(const std::string& name) const {
    auto it = arrays_.find(name);
    if (it == arrays_.end()) throw std::runtime_error("missing array " + name);
    return it->second;
  }

  double scalar(const std::string& name) const { return get(name)[0]; }

  void put(const std::string& name, std::vector<std::size_t> shape, std::vector<double> data) {
    arrays_[name] = NamedArray{std::move(shape), std::move(data)};
  }

  void write(const std::string& path) const {
    std::ofstream out(path, std::ios::binary);
    if (!out) throw std::runtime_error("cannot write " + path);
    out.write("CNA1", 4);
    for (const auto& kv : arrays_) {
      std::uint32_t len = static_cast<std::uint32_t>(kv.first.size());
      out.write(reinterpret_cast<const char*>(&len), sizeof(len));
      out.write(kv.first.data(), len);
      std::uint32_t ndim = static_cast<std::uint32_t>(kv.second.shape.size());
      out.write(reinterpret_cast<const char*>(&ndim), sizeof(ndim));
      for (std::size_t d : kv.second.shape) {
        std::uint64_t d64 = d;
        out.write(reinterpret_cast<const char*>(&d64), sizeof(d64));
      }
      out.write(reinterpret_cast<const char*>(kv.second.data.data()),
                static_cast<std::streamsize>(kv.second.data.size() * 8));
    }
  }

 private:
  std::map<std::string, NamedArray> arrays_;
};

}  // namespace comanip_bench
