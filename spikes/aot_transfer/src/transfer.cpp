// Spike: interpolation._transfer (the per-CV carry, interpolation.carry_cv) ahead of time.
// Same arithmetic in the same order as the numba kernel (float32, no FMA contraction): same bits.
#include <nanobind/nanobind.h>
#include <nanobind/ndarray.h>
#include <cstdint>

namespace nb = nanobind;
using f32 = float;
template <typename T, typename Shape>
using In = nb::ndarray<const T, Shape, nb::c_contig, nb::device::cpu>;
template <typename T, typename Shape>
using Out = nb::ndarray<T, Shape, nb::c_contig, nb::device::cpu>;

static inline f32 at(const f32 *tab, int64_t r, int i, f32 f, bool has_frac) {
    f32 v = tab[r * 16 + i];
    if (has_frac) v += f * (tab[(r + 1) * 16 + i] - v);
    return v;
}

// tab (R, 16) packed table, rows (N, 3) int32, frac (N,) or (0,), offsets (3, 3, N), weights (3, N), out (N, 3)
static void transfer(In<f32, nb::shape<-1, 16>> tab, In<int32_t, nb::shape<-1, 3>> rows, In<f32, nb::ndim<1>> frac,
                     In<f32, nb::shape<3, 3, -1>> offsets, In<f32, nb::shape<3, -1>> weights,
                     Out<f32, nb::shape<-1, 3>> out) {
    const int64_t N = (int64_t)rows.shape(0);
    const bool has_frac = (int64_t)frac.shape(0) == N;
    const f32 *T = tab.data(), *F = frac.data(), *O = offsets.data(), *W = weights.data();
    const int32_t *R = rows.data();
    f32 *P = out.data();
    nb::gil_scoped_release release;
#pragma omp parallel for schedule(static, 16384)
    for (int64_t n = 0; n < N; ++n) {
        const f32 f = has_frac ? F[n] : 0.0f;
        f32 xyz[3] = {0.0f, 0.0f, 0.0f};
        for (int k = 0; k < 3; ++k) {
            const f32 w = W[k * N + n];
            const int64_t r = R[n * 3 + k];
            const f32 d0 = O[(k * 3 + 0) * N + n], d1 = O[(k * 3 + 1) * N + n], d2 = O[(k * 3 + 2) * N + n];
            for (int i = 0; i < 3; ++i) {
                f32 c = at(T, r, 3 + i, f, has_frac) * d0;
                c += at(T, r, 6 + i, f, has_frac) * d1;
                c += at(T, r, 9 + i, f, has_frac) * d2;
                c += at(T, r, i, f, has_frac);
                c *= w;
                xyz[i] += c;
            }
        }
        P[n * 3] = xyz[0];
        P[n * 3 + 1] = xyz[1];
        P[n * 3 + 2] = xyz[2];
    }
}

NB_MODULE(_aot_transfer, m) {
    m.def("transfer", &transfer, "interpolation._transfer's carry, compiled ahead of time");
}
