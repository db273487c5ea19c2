// The native CPU tile rasterizer: binning, forward and backward of front-to-back alpha
// compositing, with the rules of splatlabel/render/rules.py (gsplat 1.5's).
//
// Every tile is independent: at::parallel_for threads take whole tiles, so a pixel's result never
// depends on the thread count. Backward writes each (tile, Gaussian) pair's gradient into its own
// slot and sums the slots per Gaussian afterwards in tile order: no atomics on gradients, the same
// bits for any thread count. Forward and backward evaluate alpha and transmittance through the
// same inline functions (built with -ffp-contract=off), so both stop at the same Gaussian.
#include <ATen/Parallel.h>
#include <torch/extension.h>

#include <algorithm>
#include <atomic>
#include <cmath>
#include <cstdint>
#include <initializer_list>
#include <limits>
#include <numeric>
#include <vector>

#include "ops.h"

namespace {

// exp(-80) is far below any alpha_min and still a normal float: the floor keeps denormals out
constexpr double kExponentFloor = -80.0;
// an exponent this far below log(alpha_min) cannot pass alpha_min, so its exp is never taken
constexpr double kSkipMargin = 1e-2;
// per pair, before the C colour gradients: d means2d (x, y), d conics (a, b, c), d log-opacity
constexpr int64_t kGeomGrads = 6;
// reduction rows (Gaussians) per parallel task
constexpr int64_t kReduceGrain = 256;
// independent partial sums of dot(): one running sum would wait on every add (a float sum is
// never reordered by the compiler), lanes fill a vector register and are added in fixed order
constexpr int64_t kDotLanes = 8;

struct Layout {
  int64_t tile_size, tiles_x, tiles_y, width, height;
  Layout(int64_t ts, int64_t w, int64_t h)
      : tile_size(ts), tiles_x((w + ts - 1) / ts), tiles_y((h + ts - 1) / ts), width(w),
        height(h) {}
  int64_t num_tiles() const { return tiles_x * tiles_y; }
  int64_t pixels() const { return tile_size * tile_size; }
};

// The compositing thresholds in the kernel's precision.
template <typename scalar_t>
struct Rules {
  scalar_t alpha_min, alpha_max, t_min, skip_below;
  Rules(double amin, double amax, double tmin)
      : alpha_min(amin), alpha_max(amax), t_min(tmin),
        skip_below(std::log(amin) - kSkipMargin) {}
};

// One Gaussian's 2D parameters as the inner loops read them.
template <typename scalar_t>
struct Splat {
  scalar_t mx, my, a, b, c;  // centre (px) and conic: sigma = a/2 dx² + b dx dy + c/2 dy²
  scalar_t log_o, cap;       // log(opacity), min(opacity, alpha_max)
  const scalar_t* color;     // [C]
};

template <typename scalar_t>
struct Scene {
  const scalar_t* means2d;    // [N, 2]
  const scalar_t* conics;     // [N, 3]
  const scalar_t* opacities;  // [N]
  const scalar_t* colors;     // [N, C]
  int64_t channels;

  Splat<scalar_t> splat(int64_t g, scalar_t alpha_max) const {
    const scalar_t o = opacities[g];
    return {means2d[2 * g], means2d[2 * g + 1], conics[3 * g], conics[3 * g + 1],
            conics[3 * g + 2], std::log(o), std::min(o, alpha_max), colors + g * channels};
  }
};

// log(opacity) - sigma of one Gaussian at every pixel of a tile, into e [P]. bias [P] is 0 for
// a pixel still compositing and -inf otherwise, so stopped pixels never pass; a branch-free loop
// the compiler vectorises. (0 + log_o) - sigma rounds exactly as log_o - sigma.
template <typename scalar_t>
inline void tile_exponents(const Splat<scalar_t>& g, const scalar_t* __restrict px,
                           const scalar_t* __restrict py, const scalar_t* __restrict bias,
                           int64_t P, scalar_t* __restrict e) {
  for (int64_t p = 0; p < P; ++p) {
    const scalar_t dx = g.mx - px[p], dy = g.my - py[p];
    e[p] = bias[p] + g.log_o - (scalar_t(0.5) * (g.a * dx * dx + g.c * dy * dy) + g.b * dx * dy);
  }
}

// alpha of a Gaussian at a pixel (0 = skipped: below alpha_min) from the raw opacity *
// exp(-sigma) of raw_alpha(e), kept beside it (a capped alpha passes no gradient to e).
template <typename scalar_t>
struct Hit {
  scalar_t alpha, raw;
};

template <typename scalar_t>
inline scalar_t raw_alpha(scalar_t e) {
  return std::exp(std::max(e, scalar_t(kExponentFloor)));
}

template <typename scalar_t>
inline Hit<scalar_t> pixel_hit(scalar_t raw, scalar_t cap, const Rules<scalar_t>& r) {
  const scalar_t alpha = std::min(raw, cap);
  return {alpha >= r.alpha_min ? alpha : scalar_t(0), raw};
}

// sum of a[i] * b[i] over n, in kDotLanes partial sums: the same bits on every call.
template <typename scalar_t>
inline scalar_t dot(const scalar_t* __restrict a, const scalar_t* __restrict b, int64_t n) {
  scalar_t part[kDotLanes] = {};
  int64_t i = 0;
  for (; i + kDotLanes <= n; i += kDotLanes) {
    for (int64_t j = 0; j < kDotLanes; ++j) part[j] += a[i + j] * b[i + j];
  }
  for (int64_t j = 0; i + j < n; ++j) part[j] += a[i + j] * b[i + j];
  scalar_t sum = 0;
  for (int64_t j = 0; j < kDotLanes; ++j) sum += part[j];
  return sum;
}

// Per-pixel state of one tile: pixel centres, image index, transmittance, the stop mask.
template <typename scalar_t>
struct TilePixels {
  std::vector<scalar_t> px, py;  // [P] pixel centres
  std::vector<int64_t> index;    // [P] row-major image index, -1 outside the image
  std::vector<scalar_t> bias;    // [P] 0 while compositing, -inf once stopped or outside
  std::vector<scalar_t> trans;   // [P] transmittance so far
  std::vector<scalar_t> e;       // [P] exponents of the current Gaussian
  std::vector<int64_t> reached;  // [P] the pixels the current Gaussian reaches, row-major
  std::vector<scalar_t> raw;     // [P] their opacity * exp(-sigma), in the order of reached
  int64_t num_reached = 0;
  int64_t live = 0;              // pixels still compositing

  void reset(const Layout& L, int64_t t) {
    const int64_t ts = L.tile_size, P = L.pixels();
    const int64_t x0 = (t % L.tiles_x) * ts, y0 = (t / L.tiles_x) * ts;
    px.resize(P);
    py.resize(P);
    index.resize(P);
    bias.resize(P);
    e.resize(P);
    reached.resize(P);
    raw.resize(P);
    trans.assign(P, scalar_t(1));
    live = 0;
    for (int64_t p = 0; p < P; ++p) {
      const int64_t x = x0 + p % ts, y = y0 + p / ts;
      const bool inside = x < L.width && y < L.height;
      px[p] = scalar_t(x) + scalar_t(0.5);
      py[p] = scalar_t(y) + scalar_t(0.5);
      index[p] = inside ? y * L.width + x : -1;
      bias[p] = inside ? scalar_t(0) : -std::numeric_limits<scalar_t>::infinity();
      live += inside;
    }
  }
  void stop(int64_t p) {
    bias[p] = -std::numeric_limits<scalar_t>::infinity();
    --live;
  }
};

// Lists the pixels of the tile g reaches (s.reached, s.num_reached, in pixel order: exponent
// left in s.e passes skip_below) with their raw alpha (s.raw). Every pixel is tested: a whole
// tile's exponents are one vectorised loop, cheaper than bounding each Gaussian's pixels first.
// The exponentials are taken in a loop of their own: independent of each other, they overlap,
// while the compositing that follows is a chain of dependent steps per pixel.
template <typename scalar_t>
inline void gather_reached(const Splat<scalar_t>& g, const Rules<scalar_t>& r,
                           TilePixels<scalar_t>& s) {
  const int64_t P = static_cast<int64_t>(s.e.size());
  tile_exponents(g, s.px.data(), s.py.data(), s.bias.data(), P, s.e.data());
  const scalar_t* __restrict e = s.e.data();
  int64_t* __restrict reached = s.reached.data();
  int64_t n = 0;
  for (int64_t p = 0; p < P; ++p) {
    if (e[p] >= r.skip_below) reached[n++] = p;
  }
  scalar_t* __restrict raw = s.raw.data();
  for (int64_t i = 0; i < n; ++i) raw[i] = raw_alpha(e[reached[i]]);
  s.num_reached = n;
}

// Tiles in order of decreasing work (ties by index): handed out one by one, the longest first,
// so threads finish together. work [T + 1] holds prefix sums of each tile's list length.
std::vector<int64_t> tile_schedule(const int64_t* work, int64_t num_tiles) {
  std::vector<int64_t> order(num_tiles);
  std::iota(order.begin(), order.end(), 0);
  std::stable_sort(order.begin(), order.end(), [&](int64_t u, int64_t v) {
    return work[u + 1] - work[u] > work[v + 1] - work[v];
  });
  return order;
}

// Runs body(tile) for every tile, taken from a shared counter by torch's threads. The counter
// only hands out work: every tile writes its own outputs, so no result depends on who took it.
template <typename Body>
void for_each_tile(const std::vector<int64_t>& order, Body body) {
  const int64_t n = static_cast<int64_t>(order.size());
  std::atomic<int64_t> next{0};
  const int64_t workers = std::max<int64_t>(1, std::min<int64_t>(at::get_num_threads(), n));
  at::parallel_for(0, workers, 1, [&](int64_t begin, int64_t end) {
    for (int64_t w = begin; w < end; ++w) {
      for (int64_t k = next.fetch_add(1); k < n; k = next.fetch_add(1)) body(order[k]);
    }
  });
}

// Inclusive prefix sums of count [n] into out [n + 1] (out[0] = 0).
void prefix(const int64_t* count, int64_t n, int64_t* out) {
  out[0] = 0;
  for (int64_t i = 0; i < n; ++i) out[i + 1] = out[i] + count[i];
}

// ---------------------------------------------------------------- binning

// Counts (tile_ids == nullptr) or fills the pairs of tile row y. Gaussians v are in depth order,
// with inclusive tile rectangles lo..hi [V, 2] (x, y); a row is only ever visited by one thread.
void bin_row(int64_t y, int64_t V, const int64_t* lo, const int64_t* hi, const int64_t* ids,
             const Layout& L, int64_t* count, const int64_t* tile_start,
             const int64_t* pair_start, int32_t* tile_ids, int32_t* pair_rank) {
  for (int64_t v = 0; v < V; ++v) {
    const int64_t lx = lo[2 * v], ly = lo[2 * v + 1], hx = hi[2 * v], hy = hi[2 * v + 1];
    if (y < ly || y > hy || hx < lx) continue;
    for (int64_t x = lx; x <= hx; ++x) {
      const int64_t t = y * L.tiles_x + x;
      const int64_t rank = count[t]++;
      if (tile_ids == nullptr) continue;
      tile_ids[tile_start[t] + rank] = static_cast<int32_t>(ids[v]);
      pair_rank[pair_start[v] + (y - ly) * (hx - lx + 1) + (x - lx)] = static_cast<int32_t>(rank);
    }
  }
}

// The float tensors of forward/backward: CPU, contiguous, all of the first one's dtype.
void check_floats(const std::vector<at::Tensor>& tensors, const char* where) {
  for (const auto& t : tensors) {
    TORCH_CHECK(t.device().is_cpu(), where, ": CPU tensors expected");
    TORCH_CHECK(t.is_contiguous(), where, ": contiguous tensors expected");
    TORCH_CHECK(t.scalar_type() == tensors[0].scalar_type(), where, ": one dtype expected, got ",
                t.scalar_type(), " and ", tensors[0].scalar_type());
  }
}

// The index tensors: CPU, contiguous, of the dtype each is read as.
void check_index(const at::Tensor& t, at::ScalarType dtype, const char* where) {
  TORCH_CHECK(t.device().is_cpu() && t.is_contiguous() && t.scalar_type() == dtype, where,
              ": contiguous CPU index tensor of type ", dtype, " expected, got ", t.scalar_type());
}

}  // namespace

// Bins Gaussians into tiles. ids [V] int64 Gaussian rows in depth order, lo/hi [V, 2] int64
// inclusive tile ranges (x, y; hi < lo: none). Returns tile_start [T + 1] int64, tile_ids [M]
// int32 (each tile's Gaussians front to back), pair_start [V + 1] int64 and pair_rank [M] int32:
// pair_start[v] + k is the k-th tile (row-major) of v's rectangle, pair_rank its place in that
// tile's list.
std::vector<at::Tensor> bin_tiles(const at::Tensor& ids, const at::Tensor& lo,
                                  const at::Tensor& hi, int64_t tile_size, int64_t width,
                                  int64_t height) {
  for (const auto* t : {&ids, &lo, &hi}) check_index(*t, at::kLong, "bin_tiles");
  const Layout L(tile_size, width, height);
  const int64_t V = ids.size(0), T = L.num_tiles();
  const int64_t *idp = ids.data_ptr<int64_t>(), *lop = lo.data_ptr<int64_t>(),
                *hip = hi.data_ptr<int64_t>();
  auto i64 = at::TensorOptions().dtype(at::kLong);
  at::Tensor pair_start = at::empty({V + 1}, i64), tile_start = at::empty({T + 1}, i64);
  std::vector<int64_t> area(V);
  for (int64_t v = 0; v < V; ++v) {
    area[v] = std::max<int64_t>(0, hip[2 * v] - lop[2 * v] + 1) *
              std::max<int64_t>(0, hip[2 * v + 1] - lop[2 * v + 1] + 1);
  }
  prefix(area.data(), V, pair_start.data_ptr<int64_t>());
  std::vector<int64_t> count(T, 0);
  at::parallel_for(0, L.tiles_y, 1, [&](int64_t b, int64_t e) {
    for (int64_t y = b; y < e; ++y)
      bin_row(y, V, lop, hip, idp, L, count.data(), nullptr, nullptr, nullptr, nullptr);
  });
  prefix(count.data(), T, tile_start.data_ptr<int64_t>());
  const int64_t M = tile_start.data_ptr<int64_t>()[T];
  auto i32 = at::TensorOptions().dtype(at::kInt);
  at::Tensor tile_ids = at::empty({M}, i32), pair_rank = at::empty({M}, i32);
  std::fill(count.begin(), count.end(), 0);
  at::parallel_for(0, L.tiles_y, 1, [&](int64_t b, int64_t e) {
    for (int64_t y = b; y < e; ++y)
      bin_row(y, V, lop, hip, idp, L, count.data(), tile_start.data_ptr<int64_t>(),
              pair_start.data_ptr<int64_t>(), tile_ids.data_ptr<int32_t>(),
              pair_rank.data_ptr<int32_t>());
  });
  return {tile_start, tile_ids, pair_start, pair_rank};
}

namespace {

// ---------------------------------------------------------------- forward

// Composites one tile front to back; returns how many list entries it used (all of them, or up
// to the one at which its last pixel stopped). image [H*W, C], trans_out [H*W]; color [P, C] is
// scratch.
template <typename scalar_t>
int64_t forward_tile(int64_t t, const Scene<scalar_t>& sc, const Rules<scalar_t>& r,
                     const Layout& L, const int64_t* tile_start, const int32_t* tile_ids,
                     TilePixels<scalar_t>& s, std::vector<scalar_t>& color, scalar_t* image,
                     scalar_t* trans_out) {
  const int64_t C = sc.channels, P = L.pixels();
  s.reset(L, t);
  color.assign(P * C, scalar_t(0));
  scalar_t* __restrict trans = s.trans.data();
  const int64_t begin = tile_start[t], end = tile_start[t + 1];
  int64_t k = begin;
  for (; k < end && s.live > 0; ++k) {
    const Splat<scalar_t> g = sc.splat(tile_ids[k], r.alpha_max);
    gather_reached(g, r, s);
    for (int64_t i = 0; i < s.num_reached; ++i) {
      const int64_t p = s.reached[i];
      const Hit<scalar_t> h = pixel_hit(s.raw[i], g.cap, r);
      if (h.alpha == scalar_t(0)) continue;
      const scalar_t t_after = trans[p] * (scalar_t(1) - h.alpha);
      if (!(t_after > r.t_min)) {
        s.stop(p);
        continue;
      }
      const scalar_t w = h.alpha * trans[p];
      scalar_t* __restrict acc = color.data() + p * C;
      for (int64_t ch = 0; ch < C; ++ch) acc[ch] += w * g.color[ch];
      trans[p] = t_after;
    }
  }
  for (int64_t p = 0; p < P; ++p) {
    const int64_t i = s.index[p];
    if (i < 0) continue;
    trans_out[i] = trans[p];
    std::copy(color.begin() + p * C, color.begin() + (p + 1) * C, image + i * C);
  }
  return k - begin;
}

}  // namespace

// Forward: means2d [N, 2], conics [N, 3], opacities [N], colors [N, C], tile_start [T + 1],
// tile_ids [M] from bin_tiles. Returns image [H, W, C], transmittance [H, W] and used [T] int64
// (list entries each tile composited before all its pixels stopped).
std::vector<at::Tensor> forward(const at::Tensor& means2d, const at::Tensor& conics,
                                const at::Tensor& opacities, const at::Tensor& colors,
                                const at::Tensor& tile_start, const at::Tensor& tile_ids,
                                int64_t tile_size, int64_t width, int64_t height,
                                double alpha_min, double alpha_max, double t_min) {
  check_floats({means2d, conics, opacities, colors}, "forward");
  check_index(tile_start, at::kLong, "forward");
  check_index(tile_ids, at::kInt, "forward");
  const Layout L(tile_size, width, height);
  const int64_t C = colors.size(1);
  at::Tensor image = at::zeros({height, width, C}, colors.options());
  at::Tensor trans = at::ones({height, width}, colors.options());
  at::Tensor used = at::zeros({L.num_tiles()}, tile_start.options());
  AT_DISPATCH_FLOATING_TYPES(colors.scalar_type(), "splatlabel_forward", [&] {
    const Scene<scalar_t> sc{means2d.data_ptr<scalar_t>(), conics.data_ptr<scalar_t>(),
                             opacities.data_ptr<scalar_t>(), colors.data_ptr<scalar_t>(), C};
    const Rules<scalar_t> r(alpha_min, alpha_max, t_min);
    const int64_t* ts = tile_start.data_ptr<int64_t>();
    const int32_t* ids = tile_ids.data_ptr<int32_t>();
    int64_t* used_p = used.data_ptr<int64_t>();
    scalar_t *img = image.data_ptr<scalar_t>(), *tr = trans.data_ptr<scalar_t>();
    const std::vector<int64_t> order = tile_schedule(ts, L.num_tiles());
    for_each_tile(order, [&](int64_t t) {
      thread_local TilePixels<scalar_t> s;
      thread_local std::vector<scalar_t> color;
      used_p[t] = forward_tile(t, sc, r, L, ts, ids, s, color, img, tr);
    });
  });
  return {image, trans, used};
}

namespace {

// ---------------------------------------------------------------- backward

// What backward carries per pixel besides TilePixels (all [P]; g_color [P, C]).
template <typename scalar_t>
struct BackwardPixels {
  std::vector<scalar_t> g_color;    // dL/d pixel colour
  std::vector<scalar_t> rest0;      // dL/dC · final colour
  std::vector<scalar_t> so_far;     // dL/dC · colour composited so far
  std::vector<scalar_t> g_a_final;  // dL/d alpha times final transmittance
  std::vector<scalar_t> q;          // dL/dC · the current Gaussian's colour, per reached pixel

  void reset(const std::vector<int64_t>& index, int64_t C, const scalar_t* image,
             const scalar_t* trans_out, const scalar_t* g_image, const scalar_t* g_alpha) {
    const int64_t P = static_cast<int64_t>(index.size());
    g_color.assign(P * C, scalar_t(0));
    rest0.assign(P, scalar_t(0));
    so_far.assign(P, scalar_t(0));
    g_a_final.assign(P, scalar_t(0));
    q.resize(P);
    for (int64_t p = 0; p < P; ++p) {
      const int64_t i = index[p];
      if (i < 0) continue;
      std::copy(g_image + i * C, g_image + (i + 1) * C, g_color.begin() + p * C);
      rest0[p] = dot(g_image + i * C, image + i * C, C);
      g_a_final[p] = g_alpha[i] * trans_out[i];
    }
  }
};

// The gradient of one (tile, Gaussian) pair, summed over the tile's pixels in pixel order, into
// out [kGeomGrads + C]. Uses dC/d alpha_j = T_j c_j - (colour behind j) / (1 - alpha_j) and
// dA/d alpha_j = T_final / (1 - alpha_j); a capped alpha passes no gradient to the exponent.
template <typename scalar_t>
void backward_pair(const Splat<scalar_t>& g, int64_t C, const Rules<scalar_t>& r,
                   TilePixels<scalar_t>& s, BackwardPixels<scalar_t>& b, scalar_t* out) {
  scalar_t* __restrict g_col = out + kGeomGrads;
  std::fill(g_col, g_col + C, scalar_t(0));
  scalar_t gx = 0, gy = 0, ga = 0, gb = 0, gc = 0, g_log_o = 0;
  scalar_t* __restrict trans = s.trans.data();
  gather_reached(g, r, s);
  scalar_t* __restrict qs = b.q.data();
  for (int64_t i = 0; i < s.num_reached; ++i)  // independent of each other, as the exponentials
    qs[i] = dot(b.g_color.data() + s.reached[i] * C, g.color, C);
  for (int64_t i = 0; i < s.num_reached; ++i) {
    const int64_t p = s.reached[i];
    const Hit<scalar_t> h = pixel_hit(s.raw[i], g.cap, r);
    if (h.alpha == scalar_t(0)) continue;
    const scalar_t one_minus = scalar_t(1) - h.alpha;
    const scalar_t t_after = trans[p] * one_minus;
    if (!(t_after > r.t_min)) {
      s.stop(p);
      continue;
    }
    const scalar_t w = h.alpha * trans[p];
    const scalar_t* __restrict gpix = b.g_color.data() + p * C;
    const scalar_t q = qs[i];
    for (int64_t ch = 0; ch < C; ++ch) g_col[ch] += w * gpix[ch];
    b.so_far[p] += w * q;
    const scalar_t rest = b.rest0[p] - b.so_far[p];
    const scalar_t g_alpha = trans[p] * q + (b.g_a_final[p] - rest) / one_minus;
    const scalar_t g_exp = h.raw < g.cap ? g_alpha * h.alpha : scalar_t(0);
    const scalar_t dx = g.mx - s.px[p], dy = g.my - s.py[p];
    gx -= g_exp * (g.a * dx + g.b * dy);
    gy -= g_exp * (g.b * dx + g.c * dy);
    ga -= g_exp * scalar_t(0.5) * dx * dx;
    gb -= g_exp * dx * dy;
    gc -= g_exp * scalar_t(0.5) * dy * dy;
    g_log_o += g_exp;
    trans[p] = t_after;
  }
  const scalar_t geom[kGeomGrads] = {gx, gy, ga, gb, gc, g_log_o};
  std::copy(geom, geom + kGeomGrads, out);
}

// Sums the pair gradients of Gaussians v in [begin, end) (depth order) over their tiles in
// row-major order into rows ids[v] of the outputs; each row belongs to one v only.
template <typename scalar_t>
void reduce_pairs(int64_t begin, int64_t end, const int64_t* ids, const int64_t* lo,
                  const int64_t* hi, const Layout& L, const int64_t* pair_start,
                  const int32_t* pair_rank, const int64_t* used, const int64_t* slot_start,
                  const scalar_t* pairs, int64_t C, scalar_t* g_geom, scalar_t* g_colors) {
  const int64_t width = kGeomGrads + C;
  for (int64_t v = begin; v < end; ++v) {
    const int64_t g = ids[v], lx = lo[2 * v], ly = lo[2 * v + 1], hx = hi[2 * v],
                  hy = hi[2 * v + 1];
    scalar_t* geom = g_geom + g * kGeomGrads;
    scalar_t* col = g_colors + g * C;
    int64_t k = pair_start[v];
    for (int64_t y = ly; y <= hy; ++y) {
      for (int64_t x = lx; x <= hx; ++x, ++k) {
        const int64_t t = y * L.tiles_x + x, rank = pair_rank[k];
        if (rank >= used[t]) continue;
        const scalar_t* src = pairs + (slot_start[t] + rank) * width;
        for (int64_t j = 0; j < kGeomGrads; ++j) geom[j] += src[j];
        for (int64_t ch = 0; ch < C; ++ch) col[ch] += src[kGeomGrads + ch];
      }
    }
  }
}

}  // namespace

// Backward of forward(): the tensors as there plus image [H, W, C] and transmittance [H, W]
// (forward's outputs), g_image [H, W, C], g_alpha [H, W], used [T], and bin_tiles' ids [V],
// lo/hi [V, 2], pair_start [V + 1], pair_rank [M]. Returns dL/d (means2d [N, 2], conics [N, 3],
// log-opacities [N], colors [N, C]).
std::vector<at::Tensor> backward(const at::Tensor& means2d, const at::Tensor& conics,
                                 const at::Tensor& opacities, const at::Tensor& colors,
                                 const at::Tensor& image, const at::Tensor& trans,
                                 const at::Tensor& g_image, const at::Tensor& g_alpha,
                                 const at::Tensor& tile_start, const at::Tensor& tile_ids,
                                 const at::Tensor& used, const at::Tensor& ids,
                                 const at::Tensor& lo, const at::Tensor& hi,
                                 const at::Tensor& pair_start, const at::Tensor& pair_rank,
                                 int64_t tile_size, int64_t width, int64_t height,
                                 double alpha_min, double alpha_max, double t_min) {
  check_floats({means2d, conics, opacities, colors, image, trans, g_image, g_alpha}, "backward");
  for (const auto* t : {&tile_start, &used, &ids, &lo, &hi, &pair_start})
    check_index(*t, at::kLong, "backward");
  for (const auto* t : {&tile_ids, &pair_rank}) check_index(*t, at::kInt, "backward");
  const Layout L(tile_size, width, height);
  const int64_t N = colors.size(0), C = colors.size(1), T = L.num_tiles();
  at::Tensor slot_start = at::empty({T + 1}, used.options());
  prefix(used.data_ptr<int64_t>(), T, slot_start.data_ptr<int64_t>());
  const int64_t slots = slot_start.data_ptr<int64_t>()[T];
  at::Tensor pairs = at::empty({slots, kGeomGrads + C}, colors.options());
  at::Tensor g_geom = at::zeros({N, kGeomGrads}, colors.options());
  at::Tensor g_colors = at::zeros({N, C}, colors.options());
  AT_DISPATCH_FLOATING_TYPES(colors.scalar_type(), "splatlabel_backward", [&] {
    const Scene<scalar_t> sc{means2d.data_ptr<scalar_t>(), conics.data_ptr<scalar_t>(),
                             opacities.data_ptr<scalar_t>(), colors.data_ptr<scalar_t>(), C};
    const Rules<scalar_t> r(alpha_min, alpha_max, t_min);
    const int64_t *ts = tile_start.data_ptr<int64_t>(), *up = used.data_ptr<int64_t>(),
                  *ss = slot_start.data_ptr<int64_t>();
    const int32_t* tid = tile_ids.data_ptr<int32_t>();
    scalar_t* pair_p = pairs.data_ptr<scalar_t>();
    const std::vector<int64_t> order = tile_schedule(ss, T);
    for_each_tile(order, [&](int64_t t) {
      thread_local TilePixels<scalar_t> s;
      thread_local BackwardPixels<scalar_t> b;
      s.reset(L, t);
      b.reset(s.index, C, image.data_ptr<scalar_t>(), trans.data_ptr<scalar_t>(),
              g_image.data_ptr<scalar_t>(), g_alpha.data_ptr<scalar_t>());
      for (int64_t k = 0; k < up[t]; ++k) {
        backward_pair(sc.splat(tid[ts[t] + k], r.alpha_max), C, r, s, b,
                      pair_p + (ss[t] + k) * (kGeomGrads + C));
      }
    });
    scalar_t *gg = g_geom.data_ptr<scalar_t>(), *gc = g_colors.data_ptr<scalar_t>();
    at::parallel_for(0, ids.size(0), kReduceGrain, [&](int64_t b, int64_t e) {
      reduce_pairs(b, e, ids.data_ptr<int64_t>(), lo.data_ptr<int64_t>(), hi.data_ptr<int64_t>(),
                   L, pair_start.data_ptr<int64_t>(), pair_rank.data_ptr<int32_t>(), up, ss,
                   pair_p, C, gg, gc);
    });
  });
  return {g_geom.slice(1, 0, 2), g_geom.slice(1, 2, 5), g_geom.select(1, 5), g_colors};
}
