// The extension's Python module: the entry points of ops.h.
#include "ops.h"

PYBIND11_MODULE(TORCH_EXTENSION_NAME, m) {
  m.def("bin_tiles", &bin_tiles, "Bin depth-sorted Gaussians into tiles");
  m.def("forward", &forward, "Composite tiles front to back");
  m.def("backward", &backward, "Gradients of forward, deterministic for any thread count");
  m.def("project_forward", &project_forward, "Project Gaussians into a pinhole camera");
  m.def("project_backward", &project_backward, "Gradients of project_forward");
}
