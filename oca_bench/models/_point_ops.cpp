// The point backbone's neighbour operations on one CPU thread: the compiled kernels of
// oca_bench.models.point_ops, which holds their torch formulations too (the path without a
// compiler, and the reference the tests compare these with). Built by `pip install`
// (pyproject.toml, [[tool.setuptools.ext-modules]]; optional).
//
// Every array is passed as (address, sizes): C-contiguous, of the dtype `dbl` names (0: float32,
// 1: float64; indices int64), checked by point_ops.py before the call. Neighbour lists are
// (Q, H) rows of support indices padded with the support size S: a padding entry reads as a zero
// feature row at the padding coordinate (1e6) and is skipped, which is what the torch formulation
// computes (its padding adds exact zeros or, for the interpolation weights, ~1e-12 relative).
//
//   influence(q (Q, 3), s (S, 3), idx (Q, H), kp (K, 3), sigma, out (Q, H, K))
//     out = max(0, 1 - ||(s_h - q) - k|| / sigma)                             (KPConv)
//   aggregate(f (S, C), idx, w (Q, H, K), out (Q, K, C))   out[q,k] = sum_h w[q,h,k] f[idx[q,h]]
//   aggregate_grad(g (Q, K, C), idx, w, out (S, C))        out[idx[q,h]] += sum_k w[q,h,k] g[q,k]
//   active_count(f (S, C), idx, count (Q,))  count = max(1, #{h : sum_c f[idx[q,h], c] > 0})
//   max_pool(f (S, C), idx, out (Q, C), rows (Q, C))       max over the neighbours (padding = 0)
//     and the row that gave it (the first maximal neighbour, S for padding)
//   scatter_rows(g (Q, C), rows (Q, C), out (S + 1, C))    out[rows[q,c], c] += g[q,c], q in order
//   interpolate(f (S, C), q (Q, 3), s (S, 3), idx (Q, H), eps, out (Q, C), w (Q, H))
//     w = 1 / (||s_h - q||^2 + eps) normalised over the real neighbours; out = sum_h w f[idx]
//   interpolate_grad(g (Q, C), idx, w, out (S, C))         out[idx[q,h]] += w[q,h] g[q]
//   group_norm(x (N, C), gamma, beta (C,), groups, eps, y (N, C), mean, rstd (G,)) and
//   group_norm_grad(dy, x, gamma, mean, rstd, dx (N, C), dgamma, dbeta (C,))   (PointGroupNorm)
//   gt_node_counts(...)   the GT node pairs' overlap counts: _gt_nodes.cpp, in this extension
// `out` arrays are written whole (zero-filled first where the kernel accumulates).

#define PY_SSIZE_T_CLEAN
#include <Python.h>

#include <cmath>
#include <cstdint>
#include <cstring>
#include <limits>
#include <type_traits>
#include <vector>

// x86-64 builds get an AVX2+FMA copy of each kernel beside the baseline one, picked at load
// time by the CPU (GCC/Clang function multiversioning); elsewhere the one portable copy.
#if defined(__x86_64__) && (defined(__GNUC__) || defined(__clang__)) && !defined(__APPLE__)
#define OCA_SIMD __attribute__((target_clones("avx2,fma", "default")))
#else
#define OCA_SIMD
#endif

namespace {

// the stack buffers' sizes; point_ops.py sends larger inputs the torch way (MAX_KERNEL_POINTS,
// MAX_NEIGHBORS)
constexpr int64_t kMaxKernel = 64;      // kernel points per layer
constexpr int64_t kMaxNeighbors = 256;  // neighbours per query

// body(std::integral_constant<int64_t, C>{}) for the channel widths compiled apart (the model's:
// 8, 16, 32, 64), C = 0 (the generic loops) for any other
template <typename Body>
void by_width(int64_t c, Body body) {
  switch (c) {
    case 8: return body(std::integral_constant<int64_t, 8>{});
    case 16: return body(std::integral_constant<int64_t, 16>{});
    case 32: return body(std::integral_constant<int64_t, 32>{});
    case 64: return body(std::integral_constant<int64_t, 64>{});
    default: return body(std::integral_constant<int64_t, 0>{});
  }
}

template <typename T>
OCA_SIMD void influence(const T* q, const T* s, const int64_t* idx, const T* kp, int64_t nq,
                        int64_t ns, int64_t h, int64_t k, double sigma, T* out) {
  const T neg_inv_sigma = static_cast<T>(-1.0 / sigma);
  T kx[kMaxKernel], ky[kMaxKernel], kz[kMaxKernel], d2[kMaxKernel];
  for (int64_t c = 0; c < k; ++c) kx[c] = kp[3 * c], ky[c] = kp[3 * c + 1], kz[c] = kp[3 * c + 2];
  for (int64_t n = 0; n < nq; ++n) {
    const T qx = q[3 * n], qy = q[3 * n + 1], qz = q[3 * n + 2];
    for (int64_t j = 0; j < h; ++j) {
      T* o = out + (n * h + j) * k;
      const int64_t i = idx[n * h + j];
      if (i < 0 || i >= ns) {
        std::memset(o, 0, sizeof(T) * k);
        continue;
      }
      const T rx = s[3 * i] - qx, ry = s[3 * i + 1] - qy, rz = s[3 * i + 2] - qz;
      for (int64_t c = 0; c < k; ++c) {  // vectorised over the kernel points
        const T dx = rx - kx[c], dy = ry - ky[c], dz = rz - kz[c];
        d2[c] = dx * dx + dy * dy + dz * dz;
      }
      for (int64_t c = 0; c < k; ++c) {
        const T w = std::sqrt(d2[c]) * neg_inv_sigma + T(1);
        o[c] = w > T(0) ? w : T(0);
      }
    }
  }
}

// Skipping a zero influence saves C multiply-adds but costs a branch that is taken at random
// (about 1 in 5 influences is non-zero): it pays from 32 channels on, not below.
template <int64_t C>
constexpr bool kSkipZeros = C == 0 || C >= 32;

// out (K, C) = sum over one query's neighbours of w[h, k] f[idx[h]], for a fixed C (one of the
// model's widths): KB kernel points at a time, their KB x C sums held in vector registers while
// each neighbour's row is loaded once for all KB; zero influences (most of them: a neighbour is
// near few kernel points) are skipped where it pays (kSkipZeros).
template <typename T, int64_t C, int64_t KB>
inline void aggregate_block(const T* const* __restrict__ rows, const int64_t* __restrict__ js,
                            int64_t m, const T* __restrict__ w, int64_t k, int64_t kb,
                            T* __restrict__ out) {
  constexpr int64_t L = 32 / sizeof(T), NV = C / L;
  typedef T V __attribute__((vector_size(32)));
  V acc[KB][NV];
  for (int64_t b = 0; b < KB; ++b)
    for (int64_t v = 0; v < NV; ++v) acc[b][v] = V{};
  for (int64_t t = 0; t < m; ++t) {
    const T* __restrict__ wr = w + js[t] * k + kb;
    V x[NV];
    for (int64_t v = 0; v < NV; ++v) std::memcpy(&x[v], rows[t] + v * L, sizeof(V));
    for (int64_t b = 0; b < KB; ++b) {
      const T a = wr[b];
      if (kSkipZeros<C> && a == T(0)) continue;
      for (int64_t v = 0; v < NV; ++v) acc[b][v] += a * x[v];
    }
  }
  for (int64_t b = 0; b < KB; ++b) std::memcpy(out + (kb + b) * C, acc[b], sizeof(T) * C);
}

// kernel points per block: sums and the row in at most about 16 registers of 32 bytes (the best
// of 1..5 at scale=cpu's widths: 8, 16 -> 5; 32 -> 3; 64 -> 2)
template <typename T, int64_t C>
constexpr int64_t kBlock = (C * static_cast<int64_t>(sizeof(T))) / 32 <= 1   ? 5
                           : (C * static_cast<int64_t>(sizeof(T))) / 32 <= 2 ? 5
                           : (C * static_cast<int64_t>(sizeof(T))) / 32 <= 4 ? 3
                                                                               : 2;

template <typename T, int64_t C>
OCA_SIMD void aggregate_c(const T* __restrict__ f, const int64_t* __restrict__ idx_all,
                          const T* __restrict__ w_all, int64_t nq, int64_t ns, int64_t h, int64_t k,
                          int64_t c_rt, T* __restrict__ out_all) {
  const int64_t c = C > 0 ? C : c_rt;
  const T* rows[kMaxNeighbors];
  int64_t js[kMaxNeighbors];
  for (int64_t n = 0; n < nq; ++n) {
    const int64_t* __restrict__ idx = idx_all + n * h;
    const T* __restrict__ w = w_all + n * h * k;
    T* __restrict__ out = out_all + n * k * c;
    int64_t m = 0;  // the real neighbours (padding skipped)
    for (int64_t j = 0; j < h && m < kMaxNeighbors; ++j) {
      const int64_t i = idx[j];
      if (i < 0 || i >= ns) continue;
      rows[m] = f + i * c;
      js[m++] = j;
    }
    if constexpr (C > 0 && C % (32 / sizeof(T)) == 0) {
      constexpr int64_t KB = kBlock<T, C>;
      int64_t kb = 0;
      for (; kb + KB <= k; kb += KB) aggregate_block<T, C, KB>(rows, js, m, w, k, kb, out);
      for (; kb < k; ++kb) aggregate_block<T, C, 1>(rows, js, m, w, k, kb, out);
    } else {
      for (int64_t kk = 0; kk < k; ++kk) {
        T* __restrict__ ok = out + kk * c;
        for (int64_t cc = 0; cc < c; ++cc) ok[cc] = T(0);
        for (int64_t t = 0; t < m; ++t) {
          const T a = w[js[t] * k + kk];
          if (a == T(0)) continue;
          const T* __restrict__ fr = rows[t];
          for (int64_t cc = 0; cc < c; ++cc) ok[cc] += a * fr[cc];
        }
      }
    }
  }
}

// One input channel (the first layer's constant feature): out[k] = sum_h w[h, k] f[idx[h]],
// vectorised over the kernel points.
template <typename T>
OCA_SIMD void aggregate_1(const T* __restrict__ f, const int64_t* __restrict__ idx,
                          const T* __restrict__ w, int64_t nq, int64_t ns, int64_t h, int64_t k,
                          T* __restrict__ out) {
  for (int64_t n = 0; n < nq; ++n) {
    T* __restrict__ o = out + n * k;
    for (int64_t kk = 0; kk < k; ++kk) o[kk] = T(0);
    for (int64_t j = 0; j < h; ++j) {
      const int64_t i = idx[n * h + j];
      if (i < 0 || i >= ns) continue;
      const T a = f[i];
      const T* __restrict__ wr = w + (n * h + j) * k;
      for (int64_t kk = 0; kk < k; ++kk) o[kk] += wr[kk] * a;
    }
  }
}

template <typename T>
OCA_SIMD void aggregate_grad_1(const T* __restrict__ g, const int64_t* __restrict__ idx,
                               const T* __restrict__ w, int64_t nq, int64_t ns, int64_t h,
                               int64_t k, T* __restrict__ out) {
  std::memset(out, 0, sizeof(T) * ns);
  for (int64_t n = 0; n < nq; ++n) {
    const T* __restrict__ gn = g + n * k;
    for (int64_t j = 0; j < h; ++j) {
      const int64_t i = idx[n * h + j];
      if (i < 0 || i >= ns) continue;
      const T* __restrict__ wr = w + (n * h + j) * k;
      T acc = T(0);
      for (int64_t kk = 0; kk < k; ++kk) acc += wr[kk] * gn[kk];
      out[i] += acc;
    }
  }
}

template <typename T>
void aggregate(const T* f, const int64_t* idx, const T* w, int64_t nq, int64_t ns, int64_t h,
               int64_t k, int64_t c, T* out) {
  if (c == 1) return aggregate_1(f, idx, w, nq, ns, h, k, out);
  by_width(c, [&](auto width) { aggregate_c<T, width()>(f, idx, w, nq, ns, h, k, c, out); });
}

// out[idx[h]] += sum_k w[h, k] g[k] for one query's neighbours (g: its (K, C) gradient)
template <typename T, int64_t C>
OCA_SIMD void aggregate_grad_c(const T* __restrict__ g, const int64_t* __restrict__ idx,
                               const T* __restrict__ w, int64_t nq, int64_t ns, int64_t h,
                               int64_t k, int64_t c_rt, T* __restrict__ out) {
  const int64_t c = C > 0 ? C : c_rt;
  std::memset(out, 0, sizeof(T) * ns * c);
  for (int64_t n = 0; n < nq; ++n) {
    const T* __restrict__ gn = g + n * k * c;
    for (int64_t j = 0; j < h; ++j) {
      const int64_t i = idx[n * h + j];
      if (i < 0 || i >= ns) continue;
      const T* __restrict__ wr = w + (n * h + j) * k;
      T* __restrict__ orow = out + i * c;
      if constexpr (C > 0) {
        // this neighbour's gradient row in C / L vector registers (GCC/Clang vector types)
        constexpr int64_t L = 32 / sizeof(T), NV = C / L;
        typedef T V __attribute__((vector_size(32)));
        V acc[NV];
        for (int64_t v = 0; v < NV; ++v) acc[v] = V{};
        for (int64_t kk = 0; kk < k; ++kk) {
          const T a = wr[kk];
          if (kSkipZeros<C> && a == T(0)) continue;
          const T* __restrict__ gk = gn + kk * C;
          for (int64_t v = 0; v < NV; ++v) {
            V x;
            std::memcpy(&x, gk + v * L, sizeof(V));
            acc[v] += a * x;
          }
        }
        for (int64_t v = 0; v < NV; ++v) {
          V y;
          std::memcpy(&y, orow + v * L, sizeof(V));
          y += acc[v];
          std::memcpy(orow + v * L, &y, sizeof(V));
        }
      } else {
        for (int64_t kk = 0; kk < k; ++kk) {
          const T a = wr[kk];
          if (a == T(0)) continue;
          const T* __restrict__ gk = gn + kk * c;
          for (int64_t cc = 0; cc < c; ++cc) orow[cc] += a * gk[cc];
        }
      }
    }
  }
}

template <typename T>
void aggregate_grad(const T* g, const int64_t* idx, const T* w, int64_t nq, int64_t ns, int64_t h,
                    int64_t k, int64_t c, T* out) {
  if (c == 1) return aggregate_grad_1(g, idx, w, nq, ns, h, k, out);
  by_width(c, [&](auto width) { aggregate_grad_c<T, width()>(g, idx, w, nq, ns, h, k, c, out); });
}

template <typename T>
OCA_SIMD void max_pool(const T* __restrict__ f, const int64_t* __restrict__ idx, int64_t nq,
                       int64_t ns, int64_t h, int64_t c, T* __restrict__ out,
                       int64_t* __restrict__ rows) {
  // the winning rows in an integer of T's width, so the compare-and-select loop vectorises
  using I = std::conditional_t<sizeof(T) == 4, int32_t, int64_t>;
  std::vector<T> zeros(c, T(0));  // the padding row
  std::vector<I> win(c);
  for (int64_t n = 0; n < nq; ++n) {
    T* __restrict__ o = out + n * c;
    I* __restrict__ r = win.data();
    for (int64_t j = 0; j < h; ++j) {
      const int64_t i = idx[n * h + j];
      const bool pad = i < 0 || i >= ns;
      const T* __restrict__ fr = pad ? zeros.data() : f + i * c;
      const I row = static_cast<I>(pad ? ns : i);
      if (j == 0) {
        for (int64_t cc = 0; cc < c; ++cc) o[cc] = fr[cc], r[cc] = row;
        continue;
      }
      for (int64_t cc = 0; cc < c; ++cc) {
        const T v = fr[cc], m = o[cc];
        // strictly greater: the first maximal neighbour wins, as torch's max(dim); a NaN wins
        const bool take = (v > m) | ((v != v) & (m == m));
        o[cc] = take ? v : m;
        r[cc] = take ? row : r[cc];
      }
    }
    for (int64_t cc = 0; cc < c; ++cc) rows[n * c + cc] = r[cc];
  }
}

// count[q] = max(1, #{h : idx[q, h] real, sum_c f[idx[q, h], c] > 0}) (KPConv's normalisation)
template <typename T>
void active_count(const T* f, const int64_t* idx, int64_t nq, int64_t ns, int64_t h, int64_t c,
                  T* count) {
  std::vector<char> active(ns);
  for (int64_t i = 0; i < ns; ++i) {
    T sum = T(0);
    for (int64_t cc = 0; cc < c; ++cc) sum += f[i * c + cc];
    active[i] = sum > T(0);
  }
  for (int64_t n = 0; n < nq; ++n) {
    int64_t m = 0;
    for (int64_t j = 0; j < h; ++j) {
      const int64_t i = idx[n * h + j];
      m += (i >= 0 && i < ns) ? active[i] : 0;
    }
    count[n] = static_cast<T>(m > 0 ? m : 1);
  }
}

template <typename T>
OCA_SIMD void scatter_rows(const T* g, const int64_t* rows, int64_t nq, int64_t ns, int64_t c,
                           T* out) {
  std::memset(out, 0, sizeof(T) * (ns + 1) * c);
  for (int64_t n = 0; n < nq; ++n)
    for (int64_t cc = 0; cc < c; ++cc) out[rows[n * c + cc] * c + cc] += g[n * c + cc];
}

// acc (chunk of up to 8 vectors of the C channels) = sum_t a_t f_t[chunk], held in registers
template <typename T>
inline void weighted_rows(const T* const* __restrict__ rows, const T* __restrict__ wts, int64_t m,
                          int64_t c, T* __restrict__ out) {
  constexpr int64_t L = 32 / sizeof(T), CH = 8;
  typedef T V __attribute__((vector_size(32)));
  int64_t c0 = 0;
  if (c % L == 0) {
    for (; c0 + CH * L <= c; c0 += CH * L) {
      V acc[CH];
      for (int64_t v = 0; v < CH; ++v) acc[v] = V{};
      for (int64_t t = 0; t < m; ++t)
        for (int64_t v = 0; v < CH; ++v) {
          V x;
          std::memcpy(&x, rows[t] + c0 + v * L, sizeof(V));
          acc[v] += wts[t] * x;
        }
      std::memcpy(out + c0, acc, sizeof(V) * CH);
    }
  }
  for (int64_t cc = c0; cc < c; ++cc) {
    T acc = T(0);
    for (int64_t t = 0; t < m; ++t) acc += wts[t] * rows[t][cc];
    out[cc] = acc;
  }
}

template <typename T>
OCA_SIMD void interpolate(const T* __restrict__ f, const T* __restrict__ q,
                          const T* __restrict__ s, const int64_t* __restrict__ idx, int64_t nq,
                          int64_t ns, int64_t h, int64_t c, double eps, T* __restrict__ out,
                          T* __restrict__ w) {
  const T* rows[kMaxNeighbors];
  T wts[kMaxNeighbors];
  for (int64_t n = 0; n < nq; ++n) {
    T* __restrict__ wr = w + n * h;
    T total = 0;
    for (int64_t j = 0; j < h; ++j) {
      const int64_t i = idx[n * h + j];
      if (i < 0 || i >= ns) {
        wr[j] = 0;
        continue;
      }
      const T dx = s[3 * i] - q[3 * n], dy = s[3 * i + 1] - q[3 * n + 1],
              dz = s[3 * i + 2] - q[3 * n + 2];
      wr[j] = T(1) / (dx * dx + dy * dy + dz * dz + static_cast<T>(eps));
      total += wr[j];
    }
    int64_t m = 0;  // the real neighbours, their normalised weights
    for (int64_t j = 0; j < h && m < kMaxNeighbors; ++j) {
      if (wr[j] == T(0)) continue;
      wr[j] /= total;
      rows[m] = f + idx[n * h + j] * c;
      wts[m++] = wr[j];
    }
    weighted_rows(rows, wts, m, c, out + n * c);
  }
}

template <typename T>
OCA_SIMD void interpolate_grad(const T* __restrict__ g, const int64_t* __restrict__ idx,
                               const T* __restrict__ w, int64_t nq, int64_t ns, int64_t h,
                               int64_t c, T* __restrict__ out) {
  std::memset(out, 0, sizeof(T) * ns * c);
  for (int64_t n = 0; n < nq; ++n) {
    const T* __restrict__ gn = g + n * c;
    for (int64_t j = 0; j < h; ++j) {
      const T a = w[n * h + j];
      if (a == T(0)) continue;
      T* __restrict__ orow = out + idx[n * h + j] * c;
      for (int64_t cc = 0; cc < c; ++cc) orow[cc] += a * gn[cc];
    }
  }
}

template <typename T>
T* P(unsigned long long a) {
  return reinterpret_cast<T*>(static_cast<uintptr_t>(a));
}

using ull = unsigned long long;

// GroupNorm over all N points of (N, C) row-major features, G groups of C / G channels:
// y = (x - mean_g) * rstd_g * gamma + beta, rstd = 1 / sqrt(var + eps) (biased variance);
// moments in double. Saves mean and rstd (G each) for the backward.
template <typename T>
OCA_SIMD void group_norm(const T* __restrict__ x, const T* __restrict__ gamma,
                         const T* __restrict__ beta, int64_t n, int64_t c, int64_t g, double eps,
                         T* __restrict__ y, T* __restrict__ mean_out, T* __restrict__ rstd_out) {
  const int64_t cg = c / g;
  std::vector<double> s1(c, 0.0), s2(c, 0.0);  // per channel, vectorised over the channels
  double* __restrict__ a1 = s1.data();
  double* __restrict__ a2 = s2.data();
  for (int64_t i = 0; i < n; ++i) {
    const T* __restrict__ xr = x + i * c;
    for (int64_t cc = 0; cc < c; ++cc) {
      const double v = xr[cc];
      a1[cc] += v;
      a2[cc] += v * v;
    }
  }
  const double m = static_cast<double>(n * cg);
  std::vector<T> scale(c), shift(c);  // y = x * scale + shift per channel
  for (int64_t gi = 0; gi < g; ++gi) {
    double t1 = 0.0, t2 = 0.0;
    for (int64_t k = 0; k < cg; ++k) t1 += a1[gi * cg + k], t2 += a2[gi * cg + k];
    const double mean = t1 / m, var = t2 / m - mean * mean;
    const double rstd = 1.0 / std::sqrt((var > 0 ? var : 0.0) + eps);
    mean_out[gi] = static_cast<T>(mean);
    rstd_out[gi] = static_cast<T>(rstd);
    for (int64_t k = 0; k < cg; ++k) {
      const int64_t cc = gi * cg + k;
      scale[cc] = static_cast<T>(rstd * gamma[cc]);
      shift[cc] = static_cast<T>(beta[cc] - mean * rstd * gamma[cc]);
    }
  }
  const T* __restrict__ sc = scale.data();
  const T* __restrict__ sh = shift.data();
  for (int64_t i = 0; i < n; ++i)
    for (int64_t cc = 0; cc < c; ++cc) y[i * c + cc] = x[i * c + cc] * sc[cc] + sh[cc];
}

// Its gradient: dgamma = sum_n dy xhat, dbeta = sum_n dy, and per group (M = N C / G)
// dx = rstd (dy gamma - mean_M(dy gamma) - xhat mean_M(dy gamma xhat)), xhat = (x - mean) rstd;
// sums over the points per channel (sum dy x rather than dy xhat: xhat's mean and scale applied
// after), in double.
template <typename T>
OCA_SIMD void group_norm_grad(const T* __restrict__ dy, const T* __restrict__ x,
                              const T* __restrict__ gamma, const T* __restrict__ mean,
                              const T* __restrict__ rstd, int64_t n, int64_t c, int64_t g,
                              T* __restrict__ dx, T* __restrict__ dgamma, T* __restrict__ dbeta) {
  const int64_t cg = c / g;
  std::vector<double> s_dy(c, 0.0), s_dyx(c, 0.0);
  double* __restrict__ a1 = s_dy.data();
  double* __restrict__ a2 = s_dyx.data();
  for (int64_t i = 0; i < n; ++i) {
    const T* __restrict__ dr = dy + i * c;
    const T* __restrict__ xr = x + i * c;
    for (int64_t cc = 0; cc < c; ++cc) {
      const double d = dr[cc];
      a1[cc] += d;
      a2[cc] += d * static_cast<double>(xr[cc]);
    }
  }
  std::vector<double> a(g, 0.0), b(g, 0.0);  // per group: mean of dy gamma, of dy gamma xhat
  for (int64_t cc = 0; cc < c; ++cc) {
    const int64_t gi = cc / cg;
    const double mu = mean[gi], rs = rstd[gi];
    const double sdyx = (a2[cc] - mu * a1[cc]) * rs;  // sum dy xhat
    dbeta[cc] = static_cast<T>(a1[cc]);
    dgamma[cc] = static_cast<T>(sdyx);
    a[gi] += a1[cc] * gamma[cc];
    b[gi] += sdyx * gamma[cc];
  }
  const double m = static_cast<double>(n * cg);
  for (int64_t gi = 0; gi < g; ++gi) a[gi] /= m, b[gi] /= m;
  // dx = dy * p + x * q + r per channel, p = rstd gamma, q = -rstd^2 b, r = rstd (mean rstd b - a)
  std::vector<T> p(c), q(c), r(c);
  for (int64_t cc = 0; cc < c; ++cc) {
    const int64_t gi = cc / cg;
    const double rs = rstd[gi];
    p[cc] = static_cast<T>(rs * gamma[cc]);
    q[cc] = static_cast<T>(-rs * rs * b[gi]);
    r[cc] = static_cast<T>(rs * (mean[gi] * rs * b[gi] - a[gi]));
  }
  const T* __restrict__ pp = p.data();
  const T* __restrict__ qq = q.data();
  const T* __restrict__ rr = r.data();
  for (int64_t i = 0; i < n; ++i)
    for (int64_t cc = 0; cc < c; ++cc)
      dx[i * c + cc] = dy[i * c + cc] * pp[cc] + x[i * c + cc] * qq[cc] + rr[cc];
}

}  // namespace

PyObject* py_gt_node_counts(PyObject*, PyObject* args);  // _gt_nodes.cpp

namespace {

// The Python side: each function parses (dtype flag, addresses, sizes), releases the GIL and
// runs its kernel for float (dbl = 0) or double (dbl = 1).
template <typename Body>
PyObject* run(int dbl, Body body) {
  Py_BEGIN_ALLOW_THREADS
  if (dbl)
    body(double{});
  else
    body(float{});
  Py_END_ALLOW_THREADS
  Py_RETURN_NONE;
}

PyObject* py_group_norm(PyObject*, PyObject* args) {
  ull x, gamma, beta, y, mean, rstd;
  long long n, c, g;
  double eps;
  int dbl;
  if (!PyArg_ParseTuple(args, "pKKKLLLdKKK", &dbl, &x, &gamma, &beta, &n, &c, &g, &eps, &y,
                        &mean, &rstd))
    return nullptr;
  return run(dbl, [&](auto t) {
    using T = decltype(t);
    group_norm(P<T>(x), P<T>(gamma), P<T>(beta), n, c, g, eps, P<T>(y), P<T>(mean), P<T>(rstd));
  });
}

PyObject* py_group_norm_grad(PyObject*, PyObject* args) {
  ull dy, x, gamma, mean, rstd, dx, dgamma, dbeta;
  long long n, c, g;
  int dbl;
  if (!PyArg_ParseTuple(args, "pKKKKKLLLKKK", &dbl, &dy, &x, &gamma, &mean, &rstd, &n, &c, &g,
                        &dx, &dgamma, &dbeta))
    return nullptr;
  return run(dbl, [&](auto t) {
    using T = decltype(t);
    group_norm_grad(P<T>(dy), P<T>(x), P<T>(gamma), P<T>(mean), P<T>(rstd), n, c, g, P<T>(dx),
                    P<T>(dgamma), P<T>(dbeta));
  });
}

PyObject* py_influence(PyObject*, PyObject* args) {
  ull q, s, idx, kp, out;
  long long nq, ns, h, k;
  double sigma;
  int dbl;
  if (!PyArg_ParseTuple(args, "pKKKKLLLLdK", &dbl, &q, &s, &idx, &kp, &nq, &ns, &h, &k, &sigma,
                        &out))
    return nullptr;
  return run(dbl, [&](auto t) {
    using T = decltype(t);
    influence(P<T>(q), P<T>(s), P<int64_t>(idx), P<T>(kp), nq, ns, h, k, sigma, P<T>(out));
  });
}

PyObject* py_aggregate(PyObject*, PyObject* args) {
  ull f, idx, w, out;
  long long nq, ns, h, k, c;
  int dbl, grad;
  if (!PyArg_ParseTuple(args, "ppKKKLLLLLK", &dbl, &grad, &f, &idx, &w, &nq, &ns, &h, &k, &c,
                        &out))
    return nullptr;
  return run(dbl, [&](auto t) {
    using T = decltype(t);
    if (grad)  // f is then the (Q, K, C) gradient, out the (S, C) one
      aggregate_grad(P<T>(f), P<int64_t>(idx), P<T>(w), nq, ns, h, k, c, P<T>(out));
    else
      aggregate(P<T>(f), P<int64_t>(idx), P<T>(w), nq, ns, h, k, c, P<T>(out));
  });
}

PyObject* py_max_pool(PyObject*, PyObject* args) {
  ull f, idx, out, rows;
  long long nq, ns, h, c;
  int dbl;
  if (!PyArg_ParseTuple(args, "pKKLLLLKK", &dbl, &f, &idx, &nq, &ns, &h, &c, &out, &rows))
    return nullptr;
  return run(dbl, [&](auto t) {
    using T = decltype(t);
    max_pool(P<T>(f), P<int64_t>(idx), nq, ns, h, c, P<T>(out), P<int64_t>(rows));
  });
}

PyObject* py_active_count(PyObject*, PyObject* args) {
  ull f, idx, count;
  long long nq, ns, h, c;
  int dbl;
  if (!PyArg_ParseTuple(args, "pKKLLLLK", &dbl, &f, &idx, &nq, &ns, &h, &c, &count))
    return nullptr;
  return run(dbl, [&](auto t) {
    using T = decltype(t);
    active_count(P<T>(f), P<int64_t>(idx), nq, ns, h, c, P<T>(count));
  });
}

PyObject* py_scatter_rows(PyObject*, PyObject* args) {
  ull g, rows, out;
  long long nq, ns, c;
  int dbl;
  if (!PyArg_ParseTuple(args, "pKKLLLK", &dbl, &g, &rows, &nq, &ns, &c, &out)) return nullptr;
  return run(dbl, [&](auto t) {
    using T = decltype(t);
    scatter_rows(P<T>(g), P<int64_t>(rows), nq, ns, c, P<T>(out));
  });
}

PyObject* py_interpolate(PyObject*, PyObject* args) {
  ull f, q, s, idx, out, w;
  long long nq, ns, h, c;
  double eps;
  int dbl;
  if (!PyArg_ParseTuple(args, "pKKKKLLLLdKK", &dbl, &f, &q, &s, &idx, &nq, &ns, &h, &c, &eps,
                        &out, &w))
    return nullptr;
  return run(dbl, [&](auto t) {
    using T = decltype(t);
    interpolate(P<T>(f), P<T>(q), P<T>(s), P<int64_t>(idx), nq, ns, h, c, eps, P<T>(out),
                P<T>(w));
  });
}

PyObject* py_interpolate_grad(PyObject*, PyObject* args) {
  ull g, idx, w, out;
  long long nq, ns, h, c;
  int dbl;
  if (!PyArg_ParseTuple(args, "pKKKLLLLK", &dbl, &g, &idx, &w, &nq, &ns, &h, &c, &out))
    return nullptr;
  return run(dbl, [&](auto t) {
    using T = decltype(t);
    interpolate_grad(P<T>(g), P<int64_t>(idx), P<T>(w), nq, ns, h, c, P<T>(out));
  });
}

PyMethodDef methods[] = {
    {"gt_node_counts", py_gt_node_counts, METH_VARARGS,
     "GT node pairs' overlap counts (_gt_nodes.cpp)."},
    {"influence", py_influence, METH_VARARGS, "KPConv kernel influences (see the file's head)."},
    {"aggregate", py_aggregate, METH_VARARGS, "Influence-weighted neighbour sums, or their grad."},
    {"max_pool", py_max_pool, METH_VARARGS, "Max over the neighbours and its rows."},
    {"group_norm", py_group_norm, METH_VARARGS, "GroupNorm over the points of (N, C)."},
    {"group_norm_grad", py_group_norm_grad, METH_VARARGS, "Its gradient."},
    {"active_count", py_active_count, METH_VARARGS, "KPConv's neighbour counts."},
    {"scatter_rows", py_scatter_rows, METH_VARARGS, "Max-pool gradient to the winning rows."},
    {"interpolate", py_interpolate, METH_VARARGS, "Inverse squared-distance interpolation."},
    {"interpolate_grad", py_interpolate_grad, METH_VARARGS, "Its gradient to the features."},
    {nullptr, nullptr, 0, nullptr}};

PyModuleDef module = {PyModuleDef_HEAD_INIT, "_point_ops",
                      "The point backbone's neighbour operations (C++).", -1, methods};

}  // namespace

PyMODINIT_FUNC PyInit__point_ops(void) { return PyModule_Create(&module); }
