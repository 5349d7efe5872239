// A dense layer's products with a few columns, the fitter's case (one column per rollout window):
// y = W x and dx = W^T dy for 2 to 8 float columns, by AVX2 and FMA kernels that stream W once and
// keep their sums in registers. Eigen's matrix product packs all of W on every call, which at four
// columns costs as much as the arithmetic: a 256 x 320 layer by 4 columns took 14.9 us by Eigen
// and 8.0 by this, its transpose 17.1 and 10.8 (one AMD EPYC core). One column stays with Eigen's
// matrix-vector product, which is as fast. The sums run in a fixed order, so the results do not
// depend on the CPU's cache sizes as Eigen's blocking does. A large layer's W^T dy is split
// between two threads when the caller is not already on one of a team's threads (the fit's
// backward pass, whose step is otherwise serial): each computes half of dx from its half of W's
// columns, with the same sums, so the result does not depend on the split. Internal to nn.cpp.
#pragma once

#include <cstdint>

#include <omp.h>

#include "grammar/nn.h"

#if defined(__AVX2__) && defined(__FMA__) && !defined(GRAMMAR_NN_DOUBLE)
#include <immintrin.h>
#define GRAMMAR_SMALL_PRODUCT 1
#endif

namespace grammar::nn::small_product {

constexpr int kMaxColumns = 8;

#ifdef GRAMMAR_SMALL_PRODUCT

inline float horizontal_sum(__m256 v) {
  __m128 s = _mm_add_ps(_mm256_castps256_ps128(v), _mm256_extractf128_ps(v, 1));
  s = _mm_add_ps(s, _mm_movehl_ps(s, s));
  s = _mm_add_ss(s, _mm_movehdup_ps(s));
  return _mm_cvtss_f32(s);
}

// Y (R x N) = W (R x K) X (K x N), column-major and contiguous, in blocks of 8 V rows: each block
// reads its rows of W once, column by column, into V x N running sums.
template <int N, int V>
void times(const float* W, int R, int K, const float* X, float* Y) {
  int i = 0;
  for (; i + 8 * V <= R; i += 8 * V) {
    __m256 sum[V][N];
    for (int v = 0; v < V; ++v)
      for (int c = 0; c < N; ++c) sum[v][c] = _mm256_setzero_ps();
    const float* w = W + i;
    for (int k = 0; k < K; ++k, w += R) {
      __m256 column[V];
      for (int v = 0; v < V; ++v) column[v] = _mm256_loadu_ps(w + 8 * v);
      for (int c = 0; c < N; ++c) {
        const __m256 x = _mm256_broadcast_ss(X + c * K + k);
        for (int v = 0; v < V; ++v) sum[v][c] = _mm256_fmadd_ps(column[v], x, sum[v][c]);
      }
    }
    for (int v = 0; v < V; ++v)
      for (int c = 0; c < N; ++c) _mm256_storeu_ps(Y + c * R + i + 8 * v, sum[v][c]);
  }
  for (; i < R; ++i)  // the rows past the last whole block
    for (int c = 0; c < N; ++c) {
      float s = 0.0f;
      for (int k = 0; k < K; ++k) s += W[k * R + i] * X[c * K + k];
      Y[c * R + i] = s;
    }
}

// G (K x N, leading dimension ldg) = W^T D, W (R x K), D (R x N): U columns of W at a time, each
// dotted with the N columns of D in 8-wide partial sums.
template <int N, int U>
void transposed_times(const float* W, int R, int K, const float* D, float* G, int ldg) {
  const int whole = R & ~7;
  int k = 0;
  for (; k + U <= K; k += U) {
    __m256 sum[U][N];
    for (int u = 0; u < U; ++u)
      for (int c = 0; c < N; ++c) sum[u][c] = _mm256_setzero_ps();
    for (int i = 0; i < whole; i += 8) {
      __m256 d[N];
      for (int c = 0; c < N; ++c) d[c] = _mm256_loadu_ps(D + c * R + i);
      for (int u = 0; u < U; ++u) {
        const __m256 w = _mm256_loadu_ps(W + (k + u) * R + i);
        for (int c = 0; c < N; ++c) sum[u][c] = _mm256_fmadd_ps(w, d[c], sum[u][c]);
      }
    }
    for (int u = 0; u < U; ++u)
      for (int c = 0; c < N; ++c) {
        float s = horizontal_sum(sum[u][c]);
        for (int i = whole; i < R; ++i) s += W[(k + u) * R + i] * D[c * R + i];
        G[c * ldg + k + u] = s;
      }
  }
  for (; k < K; ++k)
    for (int c = 0; c < N; ++c) {
      float s = 0.0f;
      for (int i = 0; i < R; ++i) s += W[k * R + i] * D[c * R + i];
      G[c * ldg + k] = s;
    }
}

// The kernels by column count (2 .. kMaxColumns): two row blocks or column pairs up to 4
// columns, one above (the sums then fill the 16 AVX registers).
using Kernel = void (*)(const float*, int, int, const float*, float*);
using TransposedKernel = void (*)(const float*, int, int, const float*, float*, int);
inline constexpr Kernel kTimes[kMaxColumns + 1] = {
    nullptr, nullptr, times<2, 2>, times<3, 2>, times<4, 2>, times<5, 1>, times<6, 1>, times<7, 1>, times<8, 1>};
inline constexpr TransposedKernel kTransposedTimes[kMaxColumns + 1] = {
    nullptr, nullptr,
    transposed_times<2, 2>, transposed_times<3, 2>, transposed_times<4, 2>, transposed_times<5, 1>,
    transposed_times<6, 1>, transposed_times<7, 1>, transposed_times<8, 1>};

#endif

// Whether these kernels take a product with `columns` columns.
inline bool applies(Eigen::Index columns) {
#ifdef GRAMMAR_SMALL_PRODUCT
  return columns >= 2 && columns <= kMaxColumns;
#else
  (void)columns;
  return false;
#endif
}

// *y = W x, where applies(x.cols()); y already has W.rows() x x.cols().
inline void times(const Matrix& W, const Matrix& x, Matrix* y) {
#ifdef GRAMMAR_SMALL_PRODUCT
  kTimes[x.cols()](W.data(), static_cast<int>(W.rows()), static_cast<int>(W.cols()), x.data(), y->data());
#else
  (void)W, (void)x, (void)y;
#endif
}

// The fewest weights for which W^T dy is split between two threads: a 256 x 320 layer (82k) by 4
// columns takes about 10 us on one core, well above what handing half to a second thread costs.
constexpr int kSplitWeights = 32 * 1024;

// *dx = W^T dy, where applies(dy.cols()); dx already has W.cols() x dy.cols(). Split by W's
// columns between two threads when W is large, two or more are allowed and none is running yet.
inline void transposed_times(const Matrix& W, const Matrix& dy, Matrix* dx) {
#ifdef GRAMMAR_SMALL_PRODUCT
  const int R = static_cast<int>(W.rows()), K = static_cast<int>(W.cols());
  const TransposedKernel kernel = kTransposedTimes[dy.cols()];
  const bool split =
      K >= 4 && static_cast<std::int64_t>(R) * K >= kSplitWeights && omp_get_max_threads() >= 2 && !omp_in_parallel();
  if (!split) return kernel(W.data(), R, K, dy.data(), dx->data(), K);
  const int half = (K / 2) & ~1;  // even, so the first part's columns pair up as they did unsplit
  const int begin[3] = {0, half, K};
#pragma omp parallel num_threads(2)
  for (int part = omp_get_thread_num(); part < 2; part += omp_get_num_threads())
    kernel(W.data() + static_cast<std::int64_t>(begin[part]) * R, R, begin[part + 1] - begin[part], dy.data(),
           dx->data() + begin[part], K);
#else
  (void)W, (void)dy, (void)dx;
#endif
}

}  // namespace grammar::nn::small_product
