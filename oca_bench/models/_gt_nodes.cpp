// The GT node pairs' overlap counts on one CPU thread: the compiled form of the counting step of
// oca_bench.models.patches.gt_node_correspondences, which holds the numpy form too (the path
// without a compiler, and what the tests compare this with). Built into the _point_ops
// extension (pyproject.toml; its method table registers py_gt_node_counts).
//
//   gt_node_counts(pix (P, 3), pix_uv (P, 2), q (Q, 3), q_uv (Q, 2), q_node (Q,), nc,
//                  levels, node_of_pix (levels, P), n_l (levels,), r3, r2,
//                  cnt_i (sum_l n_l * nc), cnt_p (sum_l n_l * nc))
//
// pix: the camera-frame points of the image's kept pixels with depth, pix_uv their (u, v);
// q: the camera-frame points of the valid point-patch entries, q_uv their projections (inf
// behind the camera), q_node their point node in [0, nc); node_of_pix[l, p]: pixel p's image
// node at level l (-1: not kept there). float64 and int64, C-contiguous.
// For every level l (counts at offset sum_{l' < l} n_l' * nc, row-major (image node, point node)):
//   cnt_i[a, b] = #{pixels p of image node a: the nearest entry of point node b to p (3D) is
//                  closer than r3 and its projection closer than r2 px}
//   cnt_p[a, b] = #{entries q of point node b: the nearest pixel of image node a to q (3D) is
//                  closer than r3 and closer than r2 px to q's projection}
// MATR's per-pair test (docs/reference.md M2.7). Ties in 3D go to the lower entry / pixel index
// (the patch's first, as an argmin over the patch). Only pairs closer than r3 are visited: a
// uniform grid over q's (x, y) with cells >= r3, each cell's entries sorted by z.

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <algorithm>
#include <cmath>
#include <cstdint>
#include <numeric>
#include <vector>

namespace {

constexpr int64_t kMaxCells = int64_t{1} << 22;  // the grid's (x, y) cells, at most

// Pairs (pixel, entry) closer than r3 in 3D, pixel by pixel, with their distances.
struct Pairs {
  std::vector<int64_t> start;  // (P + 1,) the pairs of pixel p: [start[p], start[p + 1])
  std::vector<int64_t> q;
  std::vector<double> d;
};

Pairs radius_pairs(const double* pix, int64_t np, const double* q, int64_t nq, double r3) {
  Pairs out;
  out.start.assign(np + 1, 0);
  if (nq == 0 || np == 0) return out;
  double lo[2] = {q[0], q[1]}, hi[2] = {q[0], q[1]};
  for (int64_t i = 0; i < nq; ++i)
    for (int k = 0; k < 2; ++k) {
      lo[k] = std::min(lo[k], q[3 * i + k]);
      hi[k] = std::max(hi[k], q[3 * i + k]);
    }
  double cell = r3;  // any cell >= r3 is exact (a neighbour lies in the 3 x 3 cells around)
  double area = (hi[0] - lo[0]) * (hi[1] - lo[1]);
  if (area / (cell * cell) > static_cast<double>(kMaxCells))
    cell = std::sqrt(area / static_cast<double>(kMaxCells)) * 1.0001;
  int64_t nx = static_cast<int64_t>((hi[0] - lo[0]) / cell) + 1;
  int64_t ny = static_cast<int64_t>((hi[1] - lo[1]) / cell) + 1;
  auto cell_of = [&](double v, double l, int64_t n) {
    int64_t c = static_cast<int64_t>(std::floor((v - l) / cell));
    return std::clamp<int64_t>(c, -1, n);  // -1 / n: outside the grid (no entries there)
  };
  // entries bucketed by (x, y) cell, each bucket sorted by z
  std::vector<int64_t> bucket(nq), cstart(nx * ny + 1, 0), order(nq);
  for (int64_t i = 0; i < nq; ++i) {
    int64_t cx = std::clamp<int64_t>(cell_of(q[3 * i], lo[0], nx), 0, nx - 1);
    int64_t cy = std::clamp<int64_t>(cell_of(q[3 * i + 1], lo[1], ny), 0, ny - 1);
    bucket[i] = cx * ny + cy;
    ++cstart[bucket[i] + 1];
  }
  std::partial_sum(cstart.begin(), cstart.end(), cstart.begin());
  {
    std::vector<int64_t> fill(cstart.begin(), cstart.end() - 1);
    for (int64_t i = 0; i < nq; ++i) order[fill[bucket[i]]++] = i;
  }
  std::vector<double> z(nq);
  for (int64_t c = 0; c < nx * ny; ++c) {
    auto b = order.begin() + cstart[c], e = order.begin() + cstart[c + 1];
    std::sort(b, e, [&](int64_t a, int64_t bb) { return q[3 * a + 2] < q[3 * bb + 2]; });
    for (auto it = b; it != e; ++it) z[it - order.begin()] = q[3 * *it + 2];
  }
  for (int64_t p = 0; p < np; ++p) {
    const double* x = pix + 3 * p;
    int64_t cx = cell_of(x[0], lo[0], nx), cy = cell_of(x[1], lo[1], ny);
    for (int64_t ix = std::max<int64_t>(cx - 1, 0); ix <= std::min(cx + 1, nx - 1); ++ix)
      for (int64_t iy = std::max<int64_t>(cy - 1, 0); iy <= std::min(cy + 1, ny - 1); ++iy) {
        int64_t c = ix * ny + iy;
        auto zb = z.begin() + cstart[c], ze = z.begin() + cstart[c + 1];
        for (auto it = std::lower_bound(zb, ze, x[2] - r3); it != ze && *it <= x[2] + r3; ++it) {
          int64_t j = order[it - z.begin()];
          double dx = x[0] - q[3 * j], dy = x[1] - q[3 * j + 1], dz = x[2] - q[3 * j + 2];
          double dist = std::sqrt(dx * dx + dy * dy + dz * dz);
          if (dist < r3) {
            out.q.push_back(j);
            out.d.push_back(dist);
          }
        }
      }
    out.start[p + 1] = static_cast<int64_t>(out.q.size());
  }
  return out;
}

double dist2d(const double* a, const double* b) {
  double du = a[0] - b[0], dv = a[1] - b[1];
  return std::sqrt(du * du + dv * dv);
}

// The nearest candidate per group: (distance, index) minima over the groups touched, reset
// between uses by the list of groups touched.
struct Nearest {
  std::vector<double> d;
  std::vector<int64_t> idx;
  std::vector<int64_t> touched;
  explicit Nearest(int64_t groups) : d(groups), idx(groups, -1) {}
  void offer(int64_t g, double dist, int64_t i) {
    if (idx[g] < 0) {
      touched.push_back(g);
      d[g] = dist;
      idx[g] = i;
    } else if (dist < d[g] || (dist == d[g] && i < idx[g])) {
      d[g] = dist;
      idx[g] = i;
    }
  }
  template <typename F>
  void drain(F f) {
    for (int64_t g : touched) {
      f(g, idx[g]);
      idx[g] = -1;
    }
    touched.clear();
  }
};

void gt_node_counts(const double* pix, const double* pix_uv, int64_t np, const double* q,
                    const double* q_uv, const int64_t* q_node, int64_t nq, int64_t nc,
                    int64_t levels, const int64_t* node_of_pix, const int64_t* n_l, double r3,
                    double r2, int64_t* cnt_i, int64_t* cnt_p) {
  std::vector<int64_t> offset(levels + 1, 0);
  for (int64_t l = 0; l < levels; ++l) offset[l + 1] = offset[l] + n_l[l] * nc;
  std::fill(cnt_i, cnt_i + offset[levels], 0);
  std::fill(cnt_p, cnt_p + offset[levels], 0);
  Pairs pr = radius_pairs(pix, np, q, nq, r3);
  // pixel side (the same at every level): the nearest entry of each point node
  Nearest by_node(nc);
  for (int64_t p = 0; p < np; ++p) {
    for (int64_t k = pr.start[p]; k < pr.start[p + 1]; ++k) by_node.offer(q_node[pr.q[k]], pr.d[k], pr.q[k]);
    by_node.drain([&](int64_t b, int64_t j) {
      if (!(dist2d(pix_uv + 2 * p, q_uv + 2 * j) < r2)) return;
      for (int64_t l = 0; l < levels; ++l) {
        int64_t a = node_of_pix[l * np + p];
        if (a >= 0) ++cnt_i[offset[l] + a * nc + b];
      }
    });
  }
  // point side: the pairs entry by entry, then per level the nearest pixel of each image node
  std::vector<int64_t> qstart(nq + 1, 0), qpix(pr.q.size());
  std::vector<double> qd(pr.q.size());
  for (int64_t j : pr.q) ++qstart[j + 1];
  std::partial_sum(qstart.begin(), qstart.end(), qstart.begin());
  {
    std::vector<int64_t> fill(qstart.begin(), qstart.end() - 1);
    for (int64_t p = 0; p < np; ++p)  // pixels ascending within each entry's list
      for (int64_t k = pr.start[p]; k < pr.start[p + 1]; ++k) {
        int64_t at = fill[pr.q[k]]++;
        qpix[at] = p;
        qd[at] = pr.d[k];
      }
  }
  int64_t max_nl = 0;
  for (int64_t l = 0; l < levels; ++l) max_nl = std::max(max_nl, n_l[l]);
  Nearest by_img(max_nl);
  for (int64_t l = 0; l < levels; ++l) {
    const int64_t* nodes = node_of_pix + l * np;
    for (int64_t j = 0; j < nq; ++j) {
      for (int64_t k = qstart[j]; k < qstart[j + 1]; ++k) {
        int64_t a = nodes[qpix[k]];
        if (a >= 0) by_img.offer(a, qd[k], qpix[k]);
      }
      by_img.drain([&](int64_t a, int64_t p) {
        if (dist2d(pix_uv + 2 * p, q_uv + 2 * j) < r2) ++cnt_p[offset[l] + a * nc + q_node[j]];
      });
    }
  }
}

template <typename T>
T* P(unsigned long long address) {
  return reinterpret_cast<T*>(static_cast<uintptr_t>(address));
}

}  // namespace

// Called from _point_ops.cpp's method table.
PyObject* py_gt_node_counts(PyObject*, PyObject* args) {
  unsigned long long pix, pix_uv, q, q_uv, q_node, node_of_pix, n_l, cnt_i, cnt_p;
  long long np, nq, nc, levels;
  double r3, r2;
  if (!PyArg_ParseTuple(args, "KKLKKKLLLKKddKK", &pix, &pix_uv, &np, &q, &q_uv, &q_node, &nq,
                        &nc, &levels, &node_of_pix, &n_l, &r3, &r2, &cnt_i, &cnt_p))
    return nullptr;
  Py_BEGIN_ALLOW_THREADS
  gt_node_counts(P<double>(pix), P<double>(pix_uv), np, P<double>(q), P<double>(q_uv),
                 P<int64_t>(q_node), nq, nc, levels, P<int64_t>(node_of_pix), P<int64_t>(n_l),
                 r3, r2, P<int64_t>(cnt_i), P<int64_t>(cnt_p));
  Py_END_ALLOW_THREADS
  Py_RETURN_NONE;
}
