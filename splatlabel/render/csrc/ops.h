// The extension's entry points (bound to Python in bindings.cpp): the tile rasterizer
// (rasterize.cpp) and the projection (project.cpp). Shapes are documented at each definition.
#pragma once

#include <torch/extension.h>

#include <cstdint>
#include <vector>

// The projection's rules (splatlabel.render.rules.RenderRules and the depth range).
struct ProjectRules {
  double near, far, eps2d, fov_clamp, radius_sigmas, alpha_min;
};

std::vector<at::Tensor> bin_tiles(const at::Tensor& ids, const at::Tensor& lo,
                                  const at::Tensor& hi, int64_t tile_size, int64_t width,
                                  int64_t height);

std::vector<at::Tensor> forward(const at::Tensor& means2d, const at::Tensor& conics,
                                const at::Tensor& opacities, const at::Tensor& colors,
                                const at::Tensor& tile_start, const at::Tensor& tile_ids,
                                int64_t tile_size, int64_t width, int64_t height,
                                double alpha_min, double alpha_max, double t_min);

std::vector<at::Tensor> backward(const at::Tensor& means2d, const at::Tensor& conics,
                                 const at::Tensor& opacities, const at::Tensor& colors,
                                 const at::Tensor& image, const at::Tensor& trans,
                                 const at::Tensor& g_image, const at::Tensor& g_alpha,
                                 const at::Tensor& tile_start, const at::Tensor& tile_ids,
                                 const at::Tensor& used, const at::Tensor& ids,
                                 const at::Tensor& lo, const at::Tensor& hi,
                                 const at::Tensor& pair_start, const at::Tensor& pair_rank,
                                 int64_t tile_size, int64_t width, int64_t height,
                                 double alpha_min, double alpha_max, double t_min);

std::vector<at::Tensor> project_forward(const at::Tensor& means, const at::Tensor& quats,
                                        const at::Tensor& scales, const at::Tensor& opacities,
                                        const at::Tensor& viewmat, const at::Tensor& K,
                                        int64_t width, int64_t height, double near, double far,
                                        double eps2d, double fov_clamp, double radius_sigmas,
                                        double alpha_min);

std::vector<at::Tensor> project_backward(const at::Tensor& means, const at::Tensor& quats,
                                         const at::Tensor& scales, const at::Tensor& viewmat,
                                         const at::Tensor& K, const at::Tensor& g_means2d,
                                         const at::Tensor& g_conics, const at::Tensor& g_covars2d,
                                         const at::Tensor& g_depths, int64_t width,
                                         int64_t height, double near, double far, double eps2d,
                                         double fov_clamp);
