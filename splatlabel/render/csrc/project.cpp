// The native CPU projection of 3D Gaussians into a pinhole camera and its backward, with the
// rules of splatlabel/render/projection.py (gsplat's EWA projection): the same formulas, each
// Gaussian computed in double precision whatever the tensors' dtype (a long thin Gaussian's 2D
// covariance cancels almost completely in float32), results in the tensors' dtype.
//
// Gaussians are independent: at::parallel_for takes blocks of them, and every result and
// gradient is written by the one thread that owns its Gaussian, so nothing depends on the
// thread count.
#include <ATen/Parallel.h>
#include <torch/extension.h>

#include <algorithm>
#include <array>
#include <cmath>
#include <cstdint>
#include <vector>

#include "ops.h"

namespace {

// Gaussians per parallel task
constexpr int64_t kProjectGrain = 1024;
// floor of a quaternion's squared norm before it is normalised (projection.py's clamp)
constexpr double kQuatNormFloor = 1e-24;

using Vec3 = std::array<double, 3>;
using Mat3 = std::array<Vec3, 3>;  // row-major

double dot3(const Vec3& a, const Vec3& b) { return a[0] * b[0] + a[1] * b[1] + a[2] * b[2]; }

// The camera and the rules, in double precision.
struct Camera {
  Mat3 rot;  // world -> camera rotation
  Vec3 trans;
  double fx, fy, cx, cy;
  double lim_x_pos, lim_x_neg, lim_y_pos, lim_y_neg;  // the Jacobian's clamp of x/z and y/z
  double width, height, near, far, eps2d, radius_sigmas, alpha_min;
};

Camera make_camera(const at::Tensor& viewmat, const at::Tensor& K, int64_t width,
                   int64_t height, const ProjectRules& rules) {
  const at::Tensor v = viewmat.to(at::kDouble).contiguous(), k = K.to(at::kDouble).contiguous();
  const double* vp = v.data_ptr<double>();
  const double* kp = k.data_ptr<double>();
  Camera c{};
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 3; ++j) c.rot[i][j] = vp[4 * i + j];
    c.trans[i] = vp[4 * i + 3];
  }
  c.fx = kp[0], c.fy = kp[4], c.cx = kp[2], c.cy = kp[5];
  const double w = double(width), h = double(height), half = 0.5 * rules.fov_clamp;
  c.lim_x_pos = (w - c.cx) / c.fx + half * w / c.fx;
  c.lim_x_neg = c.cx / c.fx + half * w / c.fx;
  c.lim_y_pos = (h - c.cy) / c.fy + half * h / c.fy;
  c.lim_y_neg = c.cy / c.fy + half * h / c.fy;
  c.width = w, c.height = h, c.near = rules.near, c.far = rules.far, c.eps2d = rules.eps2d;
  c.radius_sigmas = rules.radius_sigmas, c.alpha_min = rules.alpha_min;
  return c;
}

// Rotation matrix of the normalised quaternion (w, x, y, z).
Mat3 quat_rotation(double w, double x, double y, double z) {
  return {{{1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)},
           {2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)},
           {2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)}}};
}

// Everything forward computes for one Gaussian that backward needs again.
struct Projected {
  Vec3 cam;          // camera-frame mean (raw: its z is the depth)
  Vec3 safe;         // cam where in the depth range, else (0, 0, 1)
  bool in_range;
  double unit[4], inv_norm;  // normalised quaternion, 1 / its clamped norm
  bool norm_clamped;
  Mat3 quat_rot;      // rotation of the normalised quaternion
  Mat3 scale_rot;     // camera-frame R_q S (rows: camera x, y, z)
  double tx, ty;      // clamped x/z, y/z
  bool tx_free, ty_free;  // the clamp passes gradient
  Vec3 row_u, row_v;  // the rows of J R_q S
  double xx, xy, yy, det;
  bool ok;            // in range and det > 0
};

template <typename scalar_t>
Projected project_one(const Camera& c, const scalar_t* m, const scalar_t* q, const scalar_t* s) {
  Projected p{};
  for (int i = 0; i < 3; ++i)
    p.cam[i] = c.rot[i][0] * m[0] + c.rot[i][1] * m[1] + c.rot[i][2] * m[2] + c.trans[i];
  p.in_range = p.cam[2] >= c.near && p.cam[2] <= c.far;
  p.safe = p.in_range ? p.cam : Vec3{0.0, 0.0, 1.0};
  const double n2 = double(q[0]) * q[0] + double(q[1]) * q[1] + double(q[2]) * q[2] +
                    double(q[3]) * q[3];
  p.norm_clamped = !(n2 > kQuatNormFloor);
  p.inv_norm = 1.0 / std::sqrt(std::max(n2, kQuatNormFloor));
  for (int i = 0; i < 4; ++i) p.unit[i] = q[i] * p.inv_norm;
  p.quat_rot = quat_rotation(p.unit[0], p.unit[1], p.unit[2], p.unit[3]);
  for (int i = 0; i < 3; ++i)
    for (int j = 0; j < 3; ++j) {
      p.scale_rot[i][j] = 0;
      for (int k = 0; k < 3; ++k) p.scale_rot[i][j] += c.rot[i][k] * p.quat_rot[k][j] * s[j];
    }
  const double x = p.safe[0], y = p.safe[1], z = p.safe[2];
  const double rx = x / z, ry = y / z;
  p.tx = std::min(std::max(rx, -c.lim_x_neg), c.lim_x_pos);
  p.ty = std::min(std::max(ry, -c.lim_y_neg), c.lim_y_pos);
  p.tx_free = rx >= -c.lim_x_neg && rx <= c.lim_x_pos;
  p.ty_free = ry >= -c.lim_y_neg && ry <= c.lim_y_pos;
  for (int j = 0; j < 3; ++j) {
    p.row_u[j] = c.fx / z * (p.scale_rot[0][j] - p.tx * p.scale_rot[2][j]);
    p.row_v[j] = c.fy / z * (p.scale_rot[1][j] - p.ty * p.scale_rot[2][j]);
  }
  p.xx = dot3(p.row_u, p.row_u) + c.eps2d;
  p.xy = dot3(p.row_u, p.row_v);
  p.yy = dot3(p.row_v, p.row_v) + c.eps2d;
  p.det = p.xx * p.yy - p.xy * p.xy;
  p.ok = p.in_range && p.det > 0;
  return p;
}

// gsplat's screen radius and the visibility rule (projection.py's _radii_and_visibility).
void radius_and_visibility(const Camera& c, const Projected& p, double u, double v,
                           double opacity, int32_t& radius_out, bool& visible_out) {
  const double half_trace = 0.5 * (p.xx + p.yy);
  const double half_diff = 0.5 * (p.xx - p.yy);
  const double lam_max = half_trace + std::sqrt(half_diff * half_diff + p.xy * p.xy);
  const double radius = p.ok ? std::ceil(c.radius_sigmas * std::sqrt(std::max(lam_max, 0.0)))
                             : 0.0;
  const bool on_screen = u + radius > 0 && u - radius < c.width && v + radius > 0 &&
                         v - radius < c.height;
  visible_out = p.ok && on_screen && radius > 0 && opacity >= c.alpha_min;
  radius_out = visible_out ? int32_t(radius) : 0;
}

// Gradient of the normalised quaternion's rotation matrix: dL/d unit from dL/d R (g).
void quat_rotation_grad(const double* q, const Mat3& g, double* out) {
  const double w = q[0], x = q[1], y = q[2], z = q[3];
  out[0] = 2 * (-z * g[0][1] + y * g[0][2] + z * g[1][0] - x * g[1][2] - y * g[2][0] +
                x * g[2][1]);
  out[1] = 2 * (y * g[0][1] + z * g[0][2] + y * g[1][0] - 2 * x * g[1][1] - w * g[1][2] +
                z * g[2][0] + w * g[2][1] - 2 * x * g[2][2]);
  out[2] = 2 * (-2 * y * g[0][0] + x * g[0][1] + w * g[0][2] + x * g[1][0] + z * g[1][2] -
                w * g[2][0] + z * g[2][1] - 2 * y * g[2][2]);
  out[3] = 2 * (-2 * z * g[0][0] - w * g[0][1] + x * g[0][2] + w * g[1][0] - 2 * z * g[1][1] +
                y * g[1][2] + x * g[2][0] + y * g[2][1]);
}

// dL/d (xx, xy, yy) from the conic's and the covariance's gradients.
void covariance_grads(const Projected& p, const double* g_conic, const double* g_cov,
                      double& gxx, double& gxy, double& gyy) {
  gxx = g_cov[0], gxy = g_cov[1], gyy = g_cov[2];
  const double d = p.ok ? p.det : 1.0;  // a culled Gaussian's det is replaced by a constant
  gyy += g_conic[0] / d;
  gxy -= g_conic[1] / d;
  gxx += g_conic[2] / d;
  if (!p.ok) return;
  const double g_det = -(g_conic[0] * p.yy - g_conic[1] * p.xy + g_conic[2] * p.xx) / (d * d);
  gxx += g_det * p.yy;
  gyy += g_det * p.xx;
  gxy -= 2 * g_det * p.xy;
}

// One Gaussian's backward: dL/d (mean [3], quat [4], scale [3]) from dL/d (means2d [2],
// conic [3], covariance [3], depth).
template <typename scalar_t>
void backward_one(const Camera& c, const Projected& p, const scalar_t* s, const double* g_uv,
                  const double* g_conic, const double* g_cov, double g_depth, double* g_mean,
                  double* g_quat, double* g_scale) {
  double gxx, gxy, gyy;
  covariance_grads(p, g_conic, g_cov, gxx, gxy, gyy);
  Vec3 g_ru, g_rv;
  for (int j = 0; j < 3; ++j) {
    g_ru[j] = 2 * gxx * p.row_u[j] + gxy * p.row_v[j];
    g_rv[j] = 2 * gyy * p.row_v[j] + gxy * p.row_u[j];
  }
  const double x = p.safe[0], y = p.safe[1], z = p.safe[2];
  const double au = c.fx / z, av = c.fy / z;
  Mat3 g_sr{};  // dL/d scale_rot
  double g_tx = 0, g_ty = 0, g_au = 0, g_av = 0;
  for (int j = 0; j < 3; ++j) {
    g_sr[0][j] = au * g_ru[j];
    g_sr[1][j] = av * g_rv[j];
    g_sr[2][j] = -au * p.tx * g_ru[j] - av * p.ty * g_rv[j];
    g_tx -= au * g_ru[j] * p.scale_rot[2][j];
    g_ty -= av * g_rv[j] * p.scale_rot[2][j];
    g_au += g_ru[j] * (p.scale_rot[0][j] - p.tx * p.scale_rot[2][j]);
    g_av += g_rv[j] * (p.scale_rot[1][j] - p.ty * p.scale_rot[2][j]);
  }
  Vec3 g_safe{0, 0, 0};
  g_safe[2] -= (c.fx * g_au + c.fy * g_av) / (z * z);
  if (p.tx_free) g_safe[0] += g_tx / z, g_safe[2] -= g_tx * x / (z * z);
  if (p.ty_free) g_safe[1] += g_ty / z, g_safe[2] -= g_ty * y / (z * z);
  g_safe[0] += c.fx / z * g_uv[0], g_safe[2] -= c.fx * x / (z * z) * g_uv[0];
  g_safe[1] += c.fy / z * g_uv[1], g_safe[2] -= c.fy * y / (z * z) * g_uv[1];
  Vec3 g_cam = p.in_range ? g_safe : Vec3{0, 0, 0};
  g_cam[2] += g_depth;
  for (int k = 0; k < 3; ++k)
    g_mean[k] = c.rot[0][k] * g_cam[0] + c.rot[1][k] * g_cam[1] + c.rot[2][k] * g_cam[2];
  Mat3 g_rq{};  // dL/d quat_rot, through scale_rot = rot quat_rot diag(s)
  std::fill(g_scale, g_scale + 3, 0.0);
  for (int k = 0; k < 3; ++k)
    for (int j = 0; j < 3; ++j) {
      double g_m = 0;  // dL/d (quat_rot diag(s))[k][j] = (rotᵀ g_sr)[k][j]
      for (int i = 0; i < 3; ++i) g_m += c.rot[i][k] * g_sr[i][j];
      g_rq[k][j] = g_m * s[j];
      g_scale[j] += g_m * p.quat_rot[k][j];
    }
  double g_unit[4];
  quat_rotation_grad(p.unit, g_rq, g_unit);
  const double along = p.norm_clamped ? 0.0 : g_unit[0] * p.unit[0] + g_unit[1] * p.unit[1] +
                                                  g_unit[2] * p.unit[2] + g_unit[3] * p.unit[3];
  for (int i = 0; i < 4; ++i) g_quat[i] = (g_unit[i] - p.unit[i] * along) * p.inv_norm;
}

void check_project_inputs(const std::vector<at::Tensor>& tensors, const char* where) {
  for (const auto& t : tensors) {
    TORCH_CHECK(t.device().is_cpu() && t.is_contiguous(), where,
                ": contiguous CPU tensors expected");
    TORCH_CHECK(t.scalar_type() == tensors[0].scalar_type(), where, ": one dtype expected");
  }
}

}  // namespace

std::vector<at::Tensor> project_forward(const at::Tensor& means, const at::Tensor& quats,
                                        const at::Tensor& scales, const at::Tensor& opacities,
                                        const at::Tensor& viewmat, const at::Tensor& K,
                                        int64_t width, int64_t height, double near, double far,
                                        double eps2d, double fov_clamp, double radius_sigmas,
                                        double alpha_min) {
  check_project_inputs({means, quats, scales, opacities}, "project_forward");
  const ProjectRules rules{near, far, eps2d, fov_clamp, radius_sigmas, alpha_min};
  const Camera c = make_camera(viewmat, K, width, height, rules);
  const int64_t N = means.size(0);
  auto opts = means.options();
  at::Tensor means2d = at::empty({N, 2}, opts), conics = at::empty({N, 3}, opts);
  at::Tensor covars2d = at::empty({N, 3}, opts), depths = at::empty({N}, opts);
  at::Tensor radii = at::empty({N}, opts.dtype(at::kInt));
  at::Tensor visible = at::empty({N}, opts.dtype(at::kBool));
  AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "splatlabel_project_forward", [&] {
    const scalar_t *m = means.data_ptr<scalar_t>(), *q = quats.data_ptr<scalar_t>(),
                   *s = scales.data_ptr<scalar_t>(), *o = opacities.data_ptr<scalar_t>();
    scalar_t *uv = means2d.data_ptr<scalar_t>(), *con = conics.data_ptr<scalar_t>(),
             *cov = covars2d.data_ptr<scalar_t>(), *dep = depths.data_ptr<scalar_t>();
    int32_t* rad = radii.data_ptr<int32_t>();
    bool* vis = visible.data_ptr<bool>();
    at::parallel_for(0, N, kProjectGrain, [&](int64_t begin, int64_t end) {
      for (int64_t g = begin; g < end; ++g) {
        const Projected p = project_one(c, m + 3 * g, q + 4 * g, s + 3 * g);
        const double d = p.ok ? p.det : 1.0;
        const double u = c.fx * p.safe[0] / p.safe[2] + c.cx;
        const double v = c.fy * p.safe[1] / p.safe[2] + c.cy;
        uv[2 * g] = scalar_t(u), uv[2 * g + 1] = scalar_t(v);
        con[3 * g] = scalar_t(p.yy / d), con[3 * g + 1] = scalar_t(-p.xy / d);
        con[3 * g + 2] = scalar_t(p.xx / d);
        cov[3 * g] = scalar_t(p.xx), cov[3 * g + 1] = scalar_t(p.xy);
        cov[3 * g + 2] = scalar_t(p.yy);
        dep[g] = scalar_t(p.cam[2]);
        radius_and_visibility(c, p, u, v, double(o[g]), rad[g], vis[g]);
      }
    });
  });
  return {means2d, conics, covars2d, depths, radii, visible};
}

std::vector<at::Tensor> project_backward(const at::Tensor& means, const at::Tensor& quats,
                                         const at::Tensor& scales, const at::Tensor& viewmat,
                                         const at::Tensor& K, const at::Tensor& g_means2d,
                                         const at::Tensor& g_conics, const at::Tensor& g_covars2d,
                                         const at::Tensor& g_depths, int64_t width,
                                         int64_t height, double near, double far, double eps2d,
                                         double fov_clamp) {
  check_project_inputs({means, quats, scales, g_means2d, g_conics, g_covars2d, g_depths},
                       "project_backward");
  const ProjectRules rules{near, far, eps2d, fov_clamp, 0.0, 0.0};
  const Camera c = make_camera(viewmat, K, width, height, rules);
  const int64_t N = means.size(0);
  at::Tensor g_means = at::empty_like(means), g_quats = at::empty_like(quats);
  at::Tensor g_scales = at::empty_like(scales);
  AT_DISPATCH_FLOATING_TYPES(means.scalar_type(), "splatlabel_project_backward", [&] {
    const scalar_t *m = means.data_ptr<scalar_t>(), *q = quats.data_ptr<scalar_t>(),
                   *s = scales.data_ptr<scalar_t>(), *guv = g_means2d.data_ptr<scalar_t>(),
                   *gcon = g_conics.data_ptr<scalar_t>(), *gcov = g_covars2d.data_ptr<scalar_t>(),
                   *gdep = g_depths.data_ptr<scalar_t>();
    scalar_t *gm = g_means.data_ptr<scalar_t>(), *gq = g_quats.data_ptr<scalar_t>(),
             *gs = g_scales.data_ptr<scalar_t>();
    at::parallel_for(0, N, kProjectGrain, [&](int64_t begin, int64_t end) {
      for (int64_t g = begin; g < end; ++g) {
        const Projected p = project_one(c, m + 3 * g, q + 4 * g, s + 3 * g);
        const double uv[2] = {double(guv[2 * g]), double(guv[2 * g + 1])};
        const double con[3] = {double(gcon[3 * g]), double(gcon[3 * g + 1]),
                               double(gcon[3 * g + 2])};
        const double cov[3] = {double(gcov[3 * g]), double(gcov[3 * g + 1]),
                               double(gcov[3 * g + 2])};
        double mean_out[3], quat_out[4], scale_out[3];
        backward_one(c, p, s + 3 * g, uv, con, cov, double(gdep[g]), mean_out, quat_out,
                     scale_out);
        for (int i = 0; i < 3; ++i) gm[3 * g + i] = scalar_t(mean_out[i]);
        for (int i = 0; i < 4; ++i) gq[4 * g + i] = scalar_t(quat_out[i]);
        for (int i = 0; i < 3; ++i) gs[3 * g + i] = scalar_t(scale_out[i]);
      }
    });
  });
  return {g_means, g_quats, g_scales};
}
