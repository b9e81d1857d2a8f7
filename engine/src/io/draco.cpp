#include "io/draco.h"

#include <draco/attributes/point_attribute.h>
#include <draco/compression/decode.h>
#include <draco/compression/encode.h>
#include <draco/core/decoder_buffer.h>
#include <draco/core/encoder_buffer.h>
#include <draco/mesh/mesh.h>
#include <draco/mesh/triangle_soup_mesh_builder.h>
#include <draco/metadata/geometry_metadata.h>
#include <draco/point_cloud/point_cloud.h>
#include <draco/point_cloud/point_cloud_builder.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstring>
#include <exception>
#include <limits>
#include <memory>
#include <new>
#include <string>
#include <tuple>

#include "io/allocation_budget.h"
#include "io/draco_preflight.h"

namespace quadcloud::io {
namespace {

constexpr const char* kReadStage = "read_draco";
constexpr const char* kWriteStage = "write_draco";

Status parse_error(const std::string& message) { return Status(StatusCode::kParseError, kReadStage, message); }

// The attribute's value index for `point`, or -1 if the mapping does not cover it.
int64_t value_index(const draco::PointAttribute& att, draco::PointIndex point) {
  if (!att.is_mapping_identity() && point.value() >= att.indices_map_size()) return -1;
  const uint32_t v = att.mapped_index(point).value();
  if (v >= att.size()) return -1;
  return v;
}

// The per-point attributes quadcloud keeps, looked up once.
struct Attributes {
  const draco::PointAttribute* position = nullptr;
  const draco::PointAttribute* normal = nullptr;
  const draco::PointAttribute* color = nullptr;
};

StatusOr<Attributes> find_attributes(const draco::PointCloud& pc) {
  Attributes a;
  a.position = pc.GetNamedAttribute(draco::GeometryAttribute::POSITION);
  if (a.position == nullptr || (a.position->size() == 0 && pc.num_points() > 0)) {
    return parse_error("the Draco geometry has no position attribute");
  }
  if (a.position->num_components() < 3) return parse_error("the Draco positions have fewer than 3 components");
  a.normal = pc.GetNamedAttribute(draco::GeometryAttribute::NORMAL);
  if (a.normal != nullptr && a.normal->num_components() < 3) a.normal = nullptr;
  a.color = pc.GetNamedAttribute(draco::GeometryAttribute::COLOR);
  if (a.color != nullptr && a.color->num_components() < 3) a.color = nullptr;
  return a;
}

bool read_vec3(const draco::PointAttribute& att, draco::PointIndex point, Vec3* out) {
  const int64_t v = value_index(att, point);
  if (v < 0) return false;
  double value[3] = {0, 0, 0};
  if (!att.ConvertValue<double>(draco::AttributeValueIndex(static_cast<uint32_t>(v)), 3, value)) return false;
  *out = Vec3(value[0], value[1], value[2]);
  return true;
}

bool read_color(const draco::PointAttribute& att, draco::PointIndex point, std::array<uint8_t, 3>* out) {
  const int64_t v = value_index(att, point);
  if (v < 0) return false;
  const draco::AttributeValueIndex index(static_cast<uint32_t>(v));
  if (att.data_type() == draco::DT_UINT8) return att.ConvertValue<uint8_t>(index, 3, out->data());
  float value[3] = {0, 0, 0};
  if (!att.ConvertValue<float>(index, 3, value)) return false;
  const bool unit = att.data_type() == draco::DT_FLOAT32 || att.data_type() == draco::DT_FLOAT64;
  for (int i = 0; i < 3; ++i) {
    const float c = std::isfinite(value[i]) ? value[i] * (unit ? 255.0f : 1.0f) : 0.0f;
    (*out)[i] = static_cast<uint8_t>(std::clamp(std::lround(c), 0L, 255L));
  }
  return true;
}

// Points of the geometry: one per Draco point for a point cloud, one per position value for a mesh
// (`by_value`), each with the normal and colour of the first point that maps to it.
Status read_points(const draco::PointCloud& pc, const Attributes& a, bool by_value, PointCloud& cloud) {
  const std::size_t n = by_value ? a.position->size() : pc.num_points();
  cloud.positions.assign(n, Vec3::Zero());
  if (a.normal) cloud.normals.assign(n, Vec3::Zero());
  if (a.color) cloud.colors.assign(n, {0, 0, 0});
  std::vector<bool> seen(by_value ? n : 0, false);
  for (uint32_t p = 0; p < pc.num_points(); ++p) {
    const draco::PointIndex point(p);
    std::size_t slot = p;
    if (by_value) {
      const int64_t v = value_index(*a.position, point);
      if (v < 0) return parse_error("a Draco point has no position");
      if (seen[v]) continue;
      seen[v] = true;
      slot = static_cast<std::size_t>(v);
    }
    if (!read_vec3(*a.position, point, &cloud.positions[slot])) return parse_error("a Draco position cannot be read");
    if (a.normal && !read_vec3(*a.normal, point, &cloud.normals[slot])) return parse_error("a Draco normal cannot be read");
    if (a.color && !read_color(*a.color, point, &cloud.colors[slot])) return parse_error("a Draco colour cannot be read");
  }
  return Status::ok();
}

// Merge position values that are bit-for-bit equal (Draco splits a vertex into one point per
// combination of attribute values, and its decoders give each point its own position value): sort,
// not hashing. `remap[value]` is the welded vertex; vertices keep the order of their first value.
std::vector<int32_t> weld_positions(PointCloud& cloud) {
  const std::size_t n = cloud.positions.size();
  auto key = [&](std::size_t i) {
    std::array<uint64_t, 3> k;
    std::memcpy(k.data(), cloud.positions[i].data(), sizeof(k));
    return k;
  };
  std::vector<int32_t> order(n);
  for (std::size_t i = 0; i < n; ++i) order[i] = static_cast<int32_t>(i);
  std::sort(order.begin(), order.end(), [&](int32_t a, int32_t b) {
    const auto ka = key(a), kb = key(b);
    return ka != kb ? ka < kb : a < b;
  });
  std::vector<int32_t> representative(n);
  for (std::size_t k = 0; k < n; ++k) {
    const bool same = k > 0 && key(order[k]) == key(order[k - 1]);
    representative[order[k]] = same ? representative[order[k - 1]] : order[k];
  }
  std::vector<int32_t> remap(n);
  std::size_t kept = 0;
  for (std::size_t i = 0; i < n; ++i) {
    if (representative[i] != static_cast<int32_t>(i)) {
      remap[i] = remap[representative[i]];
      continue;
    }
    remap[i] = static_cast<int32_t>(kept);
    cloud.positions[kept] = cloud.positions[i];
    if (!cloud.normals.empty()) cloud.normals[kept] = cloud.normals[i];
    if (!cloud.colors.empty()) cloud.colors[kept] = cloud.colors[i];
    ++kept;
  }
  cloud.positions.resize(kept);
  if (!cloud.normals.empty()) cloud.normals.resize(kept);
  if (!cloud.colors.empty()) cloud.colors.resize(kept);
  return remap;
}

const draco::PointAttribute* added_edges_attribute(const draco::Mesh& mesh) {
  const draco::GeometryMetadata* metadata = mesh.GetMetadata();
  if (metadata == nullptr) return nullptr;
  const draco::AttributeMetadata* att_metadata = metadata->GetAttributeMetadataByStringEntry("name", "added_edges");
  if (att_metadata == nullptr) return nullptr;
  const draco::PointAttribute* att = mesh.GetAttributeByUniqueId(att_metadata->att_unique_id());
  if (att == nullptr || att->size() == 0 || att->num_components() != 1 || att->data_type() != draco::DT_UINT8) {
    return nullptr;
  }
  return att;
}

// Opposite corners of a triangle list over vertex indices `v` (3 per triangle): two corners are
// opposite when their triangles share the edge between the other two corners in opposite
// directions, and no third triangle uses that edge. Sorting, not hashing: O(C log C), deterministic.
std::vector<int32_t> opposite_corners(const std::vector<int32_t>& v) {
  const int32_t corners = static_cast<int32_t>(v.size());
  // (low vertex, high vertex, corner) of the edge opposite each corner.
  std::vector<std::tuple<int32_t, int32_t, int32_t>> edges;
  edges.reserve(corners);
  for (int32_t c = 0; c < corners; ++c) {
    const int32_t base = c - c % 3;
    const int32_t a = v[base + (c % 3 + 1) % 3];
    const int32_t b = v[base + (c % 3 + 2) % 3];
    edges.emplace_back(std::min(a, b), std::max(a, b), c);
  }
  std::sort(edges.begin(), edges.end());
  std::vector<int32_t> opposite(corners, -1);
  for (std::size_t i = 0; i < edges.size();) {
    std::size_t j = i;
    while (j < edges.size() && std::get<0>(edges[j]) == std::get<0>(edges[i]) &&
           std::get<1>(edges[j]) == std::get<1>(edges[i])) {
      ++j;
    }
    if (j - i == 2) {
      const int32_t c0 = std::get<2>(edges[i]);
      const int32_t c1 = std::get<2>(edges[i + 1]);
      const int32_t from0 = v[c0 - c0 % 3 + (c0 % 3 + 1) % 3];
      const int32_t from1 = v[c1 - c1 % 3 + (c1 % 3 + 1) % 3];
      if (from0 != from1) {  // opposite directions: a manifold, consistently oriented edge
        opposite[c0] = c1;
        opposite[c1] = c0;
      }
    }
    i = j;
  }
  return opposite;
}

// Merge triangles joined by added edges back into polygons; a group whose boundary is not one
// simple loop stays as triangles.
void restore_polygons(const std::vector<int32_t>& v, const std::vector<uint8_t>& flag, std::vector<int32_t>& offsets,
                      std::vector<int32_t>& indices) {
  const int32_t triangles = static_cast<int32_t>(v.size() / 3);
  const std::vector<int32_t> opposite = opposite_corners(v);
  auto added = [&](int32_t c) { return opposite[c] >= 0 && (flag[c] || flag[opposite[c]]); };
  std::vector<bool> visited(triangles, false);
  std::vector<int32_t> group, stack;
  std::vector<std::pair<int32_t, int32_t>> boundary;  // (from, to)
  std::vector<int32_t> loop;
  auto emit = [&](std::span<const int32_t> face) {
    indices.insert(indices.end(), face.begin(), face.end());
    offsets.push_back(static_cast<int32_t>(indices.size()));
  };
  for (int32_t t0 = 0; t0 < triangles; ++t0) {
    if (visited[t0]) continue;
    group.clear();
    stack.assign(1, t0);
    visited[t0] = true;
    while (!stack.empty()) {
      const int32_t t = stack.back();
      stack.pop_back();
      group.push_back(t);
      for (int32_t c = 3 * t; c < 3 * t + 3; ++c) {
        if (!added(c)) continue;
        const int32_t other = opposite[c] / 3;
        if (!visited[other]) {
          visited[other] = true;
          stack.push_back(other);
        }
      }
    }
    if (group.size() == 1) {
      emit(std::span<const int32_t>(v.data() + 3 * t0, 3));
      continue;
    }
    std::sort(group.begin(), group.end());
    boundary.clear();
    for (int32_t t : group) {
      for (int32_t c = 3 * t; c < 3 * t + 3; ++c) {
        if (!added(c)) boundary.emplace_back(v[3 * t + (c % 3 + 1) % 3], v[3 * t + (c % 3 + 2) % 3]);
      }
    }
    std::sort(boundary.begin(), boundary.end());
    bool simple = boundary.size() == group.size() + 2;
    for (std::size_t i = 1; simple && i < boundary.size(); ++i) simple = boundary[i].first != boundary[i - 1].first;
    loop.clear();
    if (simple) {
      // Start at the first triangle's first corner when it is on the loop, as it was written.
      int32_t start = v[3 * group[0]];
      auto find = [&](int32_t from) {
        auto it = std::lower_bound(boundary.begin(), boundary.end(), std::make_pair(from, std::numeric_limits<int32_t>::min()));
        return (it != boundary.end() && it->first == from) ? it : boundary.end();
      };
      if (find(start) == boundary.end()) start = boundary[0].first;
      int32_t at = start;
      do {
        const auto it = find(at);
        if (it == boundary.end() || loop.size() >= boundary.size()) break;
        loop.push_back(at);
        at = it->second;
      } while (at != start);
      simple = at == start && loop.size() == boundary.size();
    }
    if (simple) {
      emit(loop);
    } else {
      for (int32_t t : group) emit(std::span<const int32_t>(v.data() + 3 * t, 3));
    }
  }
}

// Faces of a decoded mesh over position-value indices; quads restored when `added_edges` is there.
Status read_faces(const draco::Mesh& mesh, const Attributes& a, const std::vector<int32_t>& remap,
                  std::vector<int32_t>& offsets, std::vector<int32_t>& indices) {
  const uint32_t faces = mesh.num_faces();
  const draco::PointAttribute* added_edges = added_edges_attribute(mesh);
  std::vector<int32_t> v(static_cast<std::size_t>(faces) * 3);
  std::vector<uint8_t> flag(added_edges ? v.size() : 0, 0);
  for (uint32_t f = 0; f < faces; ++f) {
    const draco::Mesh::Face& face = mesh.face(draco::FaceIndex(f));
    for (int c = 0; c < 3; ++c) {
      if (face[c].value() >= mesh.num_points()) return parse_error("a Draco face uses a point that does not exist");
      const int64_t value = value_index(*a.position, face[c]);
      if (value < 0) return parse_error("a Draco face corner has no position");
      v[3 * f + c] = remap[static_cast<std::size_t>(value)];
      if (added_edges) {
        const int64_t e = value_index(*added_edges, face[c]);
        uint8_t bit = 0;
        if (e >= 0 && added_edges->ConvertValue<uint8_t>(draco::AttributeValueIndex(static_cast<uint32_t>(e)), 1, &bit)) {
          flag[3 * f + c] = bit != 0;
        }
      }
    }
  }
  offsets.assign(1, 0);
  indices.clear();
  if (!added_edges) {
    offsets.reserve(faces + 1);
    indices = std::move(v);
    for (uint32_t f = 1; f <= faces; ++f) offsets.push_back(static_cast<int32_t>(3 * f));
    return Status::ok();
  }
  restore_polygons(v, flag, offsets, indices);
  return Status::ok();
}

Status from_draco_status(const draco::Status& status) {
  const StatusCode code = (status.code() == draco::Status::UNSUPPORTED_VERSION ||
                           status.code() == draco::Status::UNKNOWN_VERSION ||
                           status.code() == draco::Status::UNSUPPORTED_FEATURE)
                              ? StatusCode::kUnsupported
                              : StatusCode::kParseError;
  return Status(code, kReadStage, std::string("Draco: ") + status.error_msg_string());
}

StatusOr<ParsedGeometry> decode(std::span<const uint8_t> bytes, const ReadLimits& limits, bool keep_faces) {
  QC_ASSIGN_OR_RETURN(const DracoPreflight preflight, preflight_draco(bytes, limits));
  draco::DecoderBuffer buffer;
  buffer.Init(reinterpret_cast<const char*>(bytes.data()), bytes.size());
  draco::Decoder decoder;
  const std::size_t budget_bytes = static_cast<std::size_t>(std::clamp<int64_t>(
      std::min<int64_t>(limits.max_decoder_bytes, (int64_t{256} << 20) + 512 * static_cast<int64_t>(bytes.size())), 0,
      std::numeric_limits<int64_t>::max()));
  ParsedGeometry out;
  if (!preflight.is_mesh) {
    std::unique_ptr<draco::PointCloud> decoded;
    {
      AllocationBudget budget(budget_bytes);
      auto result = decoder.DecodePointCloudFromBuffer(&buffer);
      if (!result.ok()) return from_draco_status(result.status());
      decoded = std::move(result).value();
    }
    const draco::PointCloud& pc = *decoded;
    QC_ASSIGN_OR_RETURN(const Attributes a, find_attributes(pc));
    QC_RETURN_IF_ERROR(read_points(pc, a, false, out.cloud));
    return out;
  }
  std::unique_ptr<draco::Mesh> decoded;
  {
    AllocationBudget budget(budget_bytes);
    auto result = decoder.DecodeMeshFromBuffer(&buffer);
    if (!result.ok()) return from_draco_status(result.status());
    decoded = std::move(result).value();
  }
  const draco::Mesh& mesh = *decoded;
  QC_ASSIGN_OR_RETURN(const Attributes a, find_attributes(mesh));
  QC_RETURN_IF_ERROR(read_points(mesh, a, true, out.cloud));
  const std::vector<int32_t> remap = weld_positions(out.cloud);
  if (static_cast<int64_t>(out.cloud.positions.size()) > limits.max_points) {
    return Status(StatusCode::kTooLarge, kReadStage, "more points than the limit of " + std::to_string(limits.max_points));
  }
  if (static_cast<int64_t>(mesh.num_faces()) > limits.max_faces) {
    return Status(StatusCode::kTooLarge, kReadStage, "more faces than the limit of " + std::to_string(limits.max_faces));
  }
  QC_RETURN_IF_ERROR(read_faces(mesh, a, remap, out.face_offsets, out.face_indices));
  out.faces_in_file = static_cast<int64_t>(out.face_offsets.size()) - 1;
  if (!keep_faces) {
    out.face_offsets.assign(1, 0);
    out.face_indices = {};
  }
  return out;
}

StatusOr<std::vector<uint8_t>> finish(const draco::Status& status, const draco::EncoderBuffer& buffer) {
  if (!status.ok()) return Status(StatusCode::kInternal, kWriteStage, std::string("Draco: ") + status.error_msg_string());
  const uint8_t* data = reinterpret_cast<const uint8_t*>(buffer.data());
  return std::vector<uint8_t>(data, data + buffer.size());
}

}  // namespace

StatusOr<ParsedGeometry> read_draco(std::span<const uint8_t> bytes, const ReadLimits& limits, bool keep_faces) {
  // libdraco reports failure by status, but a hostile stream can still make it throw (bad_alloc,
  // length_error from a resize): nothing may escape.
  try {
    return decode(bytes, limits, keep_faces);
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, kReadStage,
                  "decoding the Draco stream needs more memory than allowed for its size (decompression bomb?)");
  } catch (const std::exception& e) {
    return parse_error(std::string("Draco: ") + e.what());
  }
}

StatusOr<std::vector<uint8_t>> write_draco_mesh(const Mesh& mesh, const WriteOptions& options) {
  QC_RETURN_IF_ERROR(validate_mesh(mesh, kWriteStage));
  int64_t triangles = 0;
  bool polygons = false;
  for (std::size_t f = 0; f < mesh.face_count(); ++f) {
    triangles += mesh.face_size(f) - 2;
    polygons = polygons || mesh.face_size(f) > 3;
  }
  if (triangles == 0) return Status(StatusCode::kInvalidArgument, kWriteStage, "a Draco mesh needs at least one face");
  if (triangles > std::numeric_limits<int32_t>::max() / 3) {
    return Status(StatusCode::kTooLarge, kWriteStage, "too many triangles for Draco");
  }
  const bool lossless = options.draco_position_bits <= 0;
  try {
    draco::TriangleSoupMeshBuilder builder;
    builder.Start(static_cast<int>(triangles));
    const int pos = builder.AddAttribute(draco::GeometryAttribute::POSITION, 3, lossless ? draco::DT_FLOAT64 : draco::DT_FLOAT32);
    const int edges = polygons ? builder.AddAttribute(draco::GeometryAttribute::GENERIC, 1, draco::DT_UINT8) : -1;
    if (polygons) {
      auto metadata = std::make_unique<draco::AttributeMetadata>();
      metadata->AddEntryString("name", "added_edges");
      builder.AddAttributeMetadata(edges, std::move(metadata));
    }
    int32_t t = 0;
    for (std::size_t f = 0; f < mesh.face_count(); ++f) {
      const auto face = mesh.face(f);
      const int n = static_cast<int>(face.size());
      // Fan from corner 0; corner 1 of every fan triangle but the last marks the diagonal opposite it.
      for (int k = 0; k + 2 < n; ++k, ++t) {
        const Vec3* p[3] = {&mesh.vertices[face[0]], &mesh.vertices[face[k + 1]], &mesh.vertices[face[k + 2]]};
        if (lossless) {
          builder.SetAttributeValuesForFace(pos, draco::FaceIndex(t), p[0]->data(), p[1]->data(), p[2]->data());
        } else {
          float q[3][3];
          for (int c = 0; c < 3; ++c) {
            for (int a = 0; a < 3; ++a) q[c][a] = static_cast<float>((*p[c])[a]);
          }
          builder.SetAttributeValuesForFace(pos, draco::FaceIndex(t), q[0], q[1], q[2]);
        }
        if (polygons) {
          const uint8_t zero = 0;
          const uint8_t diagonal = k + 3 < n ? 1 : 0;
          builder.SetAttributeValuesForFace(edges, draco::FaceIndex(t), &zero, &diagonal, &zero);
        }
      }
    }
    std::unique_ptr<draco::Mesh> draco_mesh = builder.Finalize();
    if (!draco_mesh) return Status(StatusCode::kInternal, kWriteStage, "Draco could not build the mesh");
    draco::Encoder encoder;
    const int speed = std::clamp(options.draco_speed, 0, 10);
    encoder.SetSpeedOptions(speed, speed);
    if (!lossless) encoder.SetAttributeQuantization(draco::GeometryAttribute::POSITION, std::clamp(options.draco_position_bits, 1, 30));
    encoder.SetEncodingMethod(draco::MESH_EDGEBREAKER_ENCODING);
    draco::EncoderBuffer buffer;
    const draco::Status status = encoder.EncodeMeshToBuffer(*draco_mesh, &buffer);
    return finish(status, buffer);
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, kWriteStage, "out of memory encoding Draco");
  }
}

StatusOr<std::vector<uint8_t>> write_draco_cloud(const PointCloud& cloud, const WriteOptions& options) {
  if (cloud.size() > static_cast<std::size_t>(std::numeric_limits<int32_t>::max())) {
    return Status(StatusCode::kTooLarge, kWriteStage, "too many points for Draco");
  }
  const bool lossless = options.draco_position_bits <= 0;
  const uint32_t n = static_cast<uint32_t>(cloud.size());
  try {
    draco::PointCloudBuilder builder;
    builder.Start(n);
    auto add_vectors = [&](draco::GeometryAttribute::Type type, const std::vector<Vec3>& values) {
      if (lossless) {
        const int att = builder.AddAttribute(type, 3, draco::DT_FLOAT64);
        for (uint32_t i = 0; i < n; ++i) builder.SetAttributeValueForPoint(att, draco::PointIndex(i), values[i].data());
      } else {
        const int att = builder.AddAttribute(type, 3, draco::DT_FLOAT32);
        for (uint32_t i = 0; i < n; ++i) {
          const float q[3] = {static_cast<float>(values[i].x()), static_cast<float>(values[i].y()),
                              static_cast<float>(values[i].z())};
          builder.SetAttributeValueForPoint(att, draco::PointIndex(i), q);
        }
      }
    };
    add_vectors(draco::GeometryAttribute::POSITION, cloud.positions);
    if (cloud.has_normals()) add_vectors(draco::GeometryAttribute::NORMAL, cloud.normals);
    if (cloud.has_colors()) {
      const int att = builder.AddAttribute(draco::GeometryAttribute::COLOR, 3, draco::DT_UINT8);
      for (uint32_t i = 0; i < n; ++i) builder.SetAttributeValueForPoint(att, draco::PointIndex(i), cloud.colors[i].data());
    }
    std::unique_ptr<draco::PointCloud> pc = builder.Finalize(false);
    if (!pc) return Status(StatusCode::kInternal, kWriteStage, "Draco could not build the point cloud");
    draco::Encoder encoder;
    const int speed = std::clamp(options.draco_speed, 0, 10);
    encoder.SetSpeedOptions(speed, speed);
    if (lossless) {
      encoder.SetEncodingMethod(draco::POINT_CLOUD_SEQUENTIAL_ENCODING);
    } else {
      encoder.SetAttributeQuantization(draco::GeometryAttribute::POSITION, std::clamp(options.draco_position_bits, 1, 30));
      encoder.SetAttributeQuantization(draco::GeometryAttribute::NORMAL, 10);
      encoder.SetEncodingMethod(draco::POINT_CLOUD_KD_TREE_ENCODING);
    }
    draco::EncoderBuffer buffer;
    const draco::Status status = encoder.EncodePointCloudToBuffer(*pc, &buffer);
    return finish(status, buffer);
  } catch (const std::bad_alloc&) {
    return Status(StatusCode::kTooLarge, kWriteStage, "out of memory encoding Draco");
  }
}

}  // namespace quadcloud::io
