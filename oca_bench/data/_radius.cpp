// Radius neighbours on one CPU thread: the compiled kernel of oca_bench.data.point_pyramid (vision3d's
// radius_neighbors does this job with nanoflann). Built by `pip install` (pyproject.toml,
// [[tool.setuptools.ext-modules]]); point_pyramid.py works without it, slower.
//
// search(queries, support, radius, limit, bits, out)
//   queries (Q, 3), support (S, 3): C-contiguous float64 buffers; S < 2**bits
//   out (Q, limit) int64: C-contiguous, writable
// Row q of `out` receives, in no particular order, the packed keys (see pack()) of the `limit`
// support points nearest to query q among those with d2 < radius^2, where d2 = dx*dx + dy*dy
// + dz*dz (dx = s.x - q.x, summed left to right, no FMA contraction: the same value as numpy's
// ((s - q) ** 2).sum(-1)); the rest of the row holds the padding key (index S). Sorting a row
// as float64 orders it by (d2, index) and `key & (2**bits - 1)` is the index. A point with a
// NaN or infinite coordinate is nobody's neighbour. The GIL is released while it runs.
//
// How: the finite support points are bucketed (counting sort) into a dense grid of cubic cells
// of side `radius` (larger where that would need more than max(32 S, 2^20) cells). Queries are
// visited in the order of their cell. For a query, the cells of each (x, y) column that its
// ball reaches form one z range, i.e. one contiguous run of bucketed points, whose distances are
// tested without branches; when more than `limit` are inside, nth_element keeps the nearest.

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <algorithm>
#include <cmath>
#include <cstring>
#include <cstdint>
#include <limits>
#include <vector>

namespace {

struct Grid {
  double origin[3];
  double cell;
  int64_t dims[3];
  std::vector<int64_t> start;   // (cells + 1) offsets into the bucketed arrays
  std::vector<double> xyz;      // bucketed support coordinates, (S, 3)
  std::vector<int64_t> index;   // bucketed -> original support index
};

int64_t cell_of(double v, double origin, double cell, int64_t dim) {
  double c = std::floor((v - origin) / cell);
  if (!(c >= 0)) return 0;  // also NaN
  if (c > static_cast<double>(dim - 1)) return dim - 1;
  return static_cast<int64_t>(c);
}

bool finite3(const double* p) {
  return std::isfinite(p[0]) && std::isfinite(p[1]) && std::isfinite(p[2]);
}

// linear id of the grid cell holding p (clamped to the grid), x slowest, z fastest
int64_t cell_id(const double* p, const double origin[3], double cell, const int64_t dims[3]) {
  int64_t c[3];
  for (int d = 0; d < 3; ++d) c[d] = cell_of(p[d], origin[d], cell, dims[d]);
  return (c[0] * dims[1] + c[1]) * dims[2] + c[2];
}

// Counting sort by cell: items i with ids[i] >= 0 in cell order (stable: by i within a cell);
// start receives the (total + 1) offsets of the cells in that order.
std::vector<int64_t> sort_by_cell(const std::vector<int64_t>& ids, int64_t total,
                                  std::vector<int64_t>& start) {
  start.assign(total + 1, 0);
  for (int64_t id : ids)
    if (id >= 0) ++start[id + 1];
  for (int64_t c = 0; c < total; ++c) start[c + 1] += start[c];
  std::vector<int64_t> fill(start.begin(), start.end() - 1), order(start[total]);
  for (int64_t i = 0; i < static_cast<int64_t>(ids.size()); ++i)
    if (ids[i] >= 0) order[fill[ids[i]]++] = i;
  return order;
}

// Buckets the finite support points (a point with a NaN or infinite coordinate is never within
// a finite radius, so it is left out); false when there are none. *span_ok is false when their
// extent along an axis overflows float64 (then nothing is bucketed).
bool build_grid(const double* s, int64_t n, double radius, Grid& g, bool* span_ok) {
  const double inf = std::numeric_limits<double>::infinity();
  double lo[3] = {inf, inf, inf}, hi[3] = {-inf, -inf, -inf};
  int64_t finite = 0;
  for (int64_t i = 0; i < n; ++i) {
    if (!finite3(s + 3 * i)) continue;
    ++finite;
    for (int d = 0; d < 3; ++d) {
      lo[d] = std::min(lo[d], s[3 * i + d]);
      hi[d] = std::max(hi[d], s[3 * i + d]);
    }
  }
  *span_ok = true;
  if (finite == 0) return false;
  for (int d = 0; d < 3; ++d) *span_ok = *span_ok && std::isfinite(hi[d] - lo[d]);
  if (!*span_ok) return false;
  const double max_cells = std::max(32.0 * static_cast<double>(n), 1048576.0);
  double cell = radius;  // measured fastest on 30k-point fragments (r / 2: more column overhead)
  for (;;) {
    double cells = 1;
    for (int d = 0; d < 3; ++d) cells *= std::floor((hi[d] - lo[d]) / cell) + 1;
    if (cells <= max_cells) break;
    cell *= std::max(1.05, std::cbrt(cells / max_cells));
  }
  g.cell = cell;
  int64_t total = 1;
  for (int d = 0; d < 3; ++d) {
    g.origin[d] = lo[d];
    g.dims[d] = static_cast<int64_t>(std::floor((hi[d] - lo[d]) / cell)) + 1;
    total *= g.dims[d];
  }
  std::vector<int64_t> ids(n);
  for (int64_t i = 0; i < n; ++i)
    ids[i] = finite3(s + 3 * i) ? cell_id(s + 3 * i, g.origin, cell, g.dims) : -1;
  g.index = sort_by_cell(ids, total, g.start);  // a cell keeps its points in index order
  g.xyz.resize(3 * finite);
  for (int64_t slot = 0; slot < finite; ++slot)
    for (int d = 0; d < 3; ++d) g.xyz[3 * slot + d] = s[3 * g.index[slot] + d];
  return true;
}

// squared distance from coordinate v to the cell slab [k, k + 1) * cell + origin (0 inside)
double slab_d2(double v, int64_t k, double origin, double cell) {
  double a = origin + k * cell, b = a + cell;
  double t = v < a ? a - v : (v > b ? v - b : 0.0);
  return t * t;
}

// the queries in the order of the grid cell they fall in (clamped to the grid), so that
// consecutive queries read the same bucketed support points
std::vector<int64_t> query_order(const double* q, int64_t nq, const Grid& g) {
  std::vector<int64_t> ids(nq), start;
  for (int64_t i = 0; i < nq; ++i) ids[i] = cell_id(q + 3 * i, g.origin, g.cell, g.dims);
  return sort_by_cell(ids, static_cast<int64_t>(g.start.size()) - 1, start);
}

// Packs (d2, index) into one key that orders as the pair does, up to ties in the low `bits`
// mantissa bits of d2: the d2 bit pattern with its low `bits` bits replaced by the index, plus one
// in the exponent (so that no key is a subnormal float64 pattern; numpy sorts the keys as
// float64, which orders them as integers).
inline uint64_t pack(double d2, int64_t index, int bits) {
  uint64_t u;
  std::memcpy(&u, &d2, sizeof u);
  return (((u >> bits) << bits) | static_cast<uint64_t>(index)) + (uint64_t(1) << 52);
}

// false when the support's extent overflows float64 (see build_grid)
bool search(const double* q, int64_t nq, const double* s, int64_t ns, double radius,
            int64_t limit, int bits, uint64_t fill, uint64_t* out) {
  for (int64_t i = 0; i < nq * limit; ++i) out[i] = fill;
  if (ns == 0 || nq == 0 || limit == 0) return true;
  Grid g;
  bool span_ok = true;
  if (!build_grid(s, ns, radius, g, &span_ok)) return span_ok;
  const double r2 = radius * radius;
  const double cell = g.cell;
  std::vector<uint64_t> hits(1024);
  const std::vector<int64_t> order = query_order(q, nq, g);
  for (int64_t qi : order) {
    const double x = q[3 * qi], y = q[3 * qi + 1], z = q[3 * qi + 2];
    const double p[3] = {x, y, z};
    int64_t lo[3], hi[3];
    bool empty = !finite3(p);  // a NaN or infinite query has no neighbours
    for (int d = 0; d < 3 && !empty; ++d) {
      double a = std::floor((p[d] - radius - g.origin[d]) / cell);
      double b = std::floor((p[d] + radius - g.origin[d]) / cell);
      if (b < 0 || a > static_cast<double>(g.dims[d] - 1)) empty = true;
      lo[d] = a < 0 ? 0 : static_cast<int64_t>(a);
      hi[d] = b > static_cast<double>(g.dims[d] - 1) ? g.dims[d] - 1 : static_cast<int64_t>(b);
    }
    if (empty) continue;
    int64_t n = 0;
    for (int64_t cx = lo[0]; cx <= hi[0]; ++cx) {
      const double ex = slab_d2(x, cx, g.origin[0], cell);
      if (ex >= r2) continue;
      for (int64_t cy = lo[1]; cy <= hi[1]; ++cy) {
        const double exy = ex + slab_d2(y, cy, g.origin[1], cell);
        if (exy >= r2) continue;
        // the z cells that this column's part of the ball reaches, widened by one cell on each
        // side against rounding (the distance test decides)
        const double h = std::sqrt(r2 - exy);
        const double za = std::floor((z - h - g.origin[2]) / cell) - 1;
        const double zb = std::floor((z + h - g.origin[2]) / cell) + 1;
        const int64_t z0 = za < static_cast<double>(lo[2]) ? lo[2] : static_cast<int64_t>(za);
        const int64_t z1 = zb > static_cast<double>(hi[2]) ? hi[2] : static_cast<int64_t>(zb);
        if (z0 > z1) continue;
        const int64_t base = (cx * g.dims[1] + cy) * g.dims[2];
        const int64_t b = g.start[base + z0], e = g.start[base + z1 + 1];
        if (n + (e - b) > static_cast<int64_t>(hits.size())) hits.resize(2 * (n + (e - b)));
        uint64_t* h_out = hits.data();
        const double* pt = g.xyz.data() + 3 * b;
        for (int64_t k = b; k < e; ++k, pt += 3) {  // branch-free: write, keep if inside
          const double dx = pt[0] - x, dy = pt[1] - y, dz = pt[2] - z;
          double d2 = dx * dx + dy * dy;
          d2 += dz * dz;
          h_out[n] = pack(d2, g.index[k], bits);
          n += d2 < r2;
        }
      }
    }
    if (n > limit) {
      std::nth_element(hits.begin(), hits.begin() + limit, hits.begin() + n);
      n = limit;
    }
    std::copy(hits.begin(), hits.begin() + n, out + qi * limit);
  }
  return true;
}

bool check(const Py_buffer& b, Py_ssize_t items, Py_ssize_t itemsize, const char* what) {
  if (b.len != items * itemsize) {
    PyErr_Format(PyExc_ValueError, "_radius.search: %s has %zd bytes, expected %zd", what,
                 b.len, items * itemsize);
    return false;
  }
  return true;
}

PyObject* py_search(PyObject*, PyObject* args) {
  Py_buffer q, s, out;
  double radius;
  Py_ssize_t limit;
  int bits;
  if (!PyArg_ParseTuple(args, "y*y*dniw*", &q, &s, &radius, &limit, &bits, &out)) return nullptr;
  const Py_ssize_t nq = q.len / (3 * sizeof(double)), ns = s.len / (3 * sizeof(double));
  bool ok = check(q, 3 * nq, sizeof(double), "queries") &&
            check(s, 3 * ns, sizeof(double), "support") &&
            check(out, nq * limit, sizeof(uint64_t), "out");
  if (ok && !(limit >= 0 && radius > 0 && std::isfinite(radius) && bits >= 1 && bits <= 40 &&
              (static_cast<int64_t>(ns) >> bits) == 0)) {
    PyErr_SetString(PyExc_ValueError,
                    "_radius.search: needs limit >= 0, a finite radius > 0 and "
                    "len(support) < 2**bits <= 2**40");
    ok = false;
  }
  if (ok) {
    // the padding key: the largest finite float64 pattern, with the index S in its low bits
    const uint64_t max_finite = 0x7FEFFFFFFFFFFFFFull;
    const uint64_t fill = ((max_finite >> bits) << bits) | static_cast<uint64_t>(ns);
    bool span_ok = true;
    Py_BEGIN_ALLOW_THREADS
    span_ok = search(static_cast<const double*>(q.buf), nq, static_cast<const double*>(s.buf),
                     ns, radius, limit, bits, fill, static_cast<uint64_t*>(out.buf));
    Py_END_ALLOW_THREADS
    if (!span_ok) {
      PyErr_SetString(PyExc_ValueError,
                      "_radius.search: the support points span more than the float64 range");
      ok = false;
    }
  }
  PyBuffer_Release(&q);
  PyBuffer_Release(&s);
  PyBuffer_Release(&out);
  if (!ok) return nullptr;
  Py_RETURN_NONE;
}

PyMethodDef methods[] = {
    {"search", py_search, METH_VARARGS,
     "search(queries, support, radius, limit, bits, out): packed keys of the nearest hits"},
    {nullptr, nullptr, 0, nullptr}};

PyModuleDef module = {
    PyModuleDef_HEAD_INIT, "_radius", "Radius neighbours (C++).", -1, methods,
    nullptr, nullptr, nullptr, nullptr};

}  // namespace

PyMODINIT_FUNC PyInit__radius(void) { return PyModule_Create(&module); }
