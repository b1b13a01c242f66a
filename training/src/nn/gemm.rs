//! Dense-layer matrix products for the MLP's shapes: a long batch (128 to 1024 rows) against
//! narrow weights (`k, n <= 64`), with kernels written for them (AVX-512F where the CPU has
//! it, else AVX2 + FMA) and `matrixmultiply`'s SGEMM as the portable fallback.
//!
//! Why: at these shapes SGEMM spends much of its time packing A (the whole batch) into panels
//! before a kernel that then runs over only 64 columns; perf put 55% of the training time in
//! its kernel and packing. Here B (at most 64 x 64 floats, 16 KiB) stays in L1 and A is read
//! in place: each 6 x 16 tile of C is 12 AVX registers, updated by broadcasting one element of
//! A per row and multiplying it into two 8-float registers of B (the register blocking of BLIS's
//! Haswell `sgemm` micro-kernel, 6 x 16: Van Zee & van de Geijn 2015, "BLIS: A Framework for
//! Rapidly Instantiating BLAS Functionality", and `bli_gemm_haswell_asm_6x16`). A's strides
//! are free, so the same kernel computes `A^T dZ` (the weight gradient) without a transpose.
//!
//! Determinism: every element of C is one chain of fused multiply-adds over `t = 0, 1, ..., k-1`
//! in order, starting from 0 (or from C when accumulating), whatever the tile it falls in or the
//! number of rows in the call. So a row's result does not depend on how a batch is split, and
//! nothing depends on threads. The two paths (and two CPUs with and without FMA) differ in the
//! last bits.

/// Which implementation computes a product.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Path {
    /// The kernels here, with AVX-512F (16-float registers) where the output width is a multiple
    /// of 16, else as [`Path::Avx2Fma`] (x86_64 only, checked at run time).
    Avx512,
    /// The kernels here, with AVX2 and FMA (x86_64 only, checked at run time).
    Avx2Fma,
    /// `matrixmultiply`'s SGEMM (any CPU).
    Portable,
}

impl Path {
    /// The fastest path this CPU supports (std caches the CPUID query: a load and a test).
    #[inline]
    pub fn detect() -> Path {
        #[cfg(target_arch = "x86_64")]
        {
            if std::arch::is_x86_feature_detected!("avx2")
                && std::arch::is_x86_feature_detected!("fma")
            {
                if std::arch::is_x86_feature_detected!("avx512f") {
                    return Path::Avx512;
                }
                return Path::Avx2Fma;
            }
        }
        Path::Portable
    }

    /// Whether this path can run on this CPU.
    pub fn available(self) -> bool {
        matches!(
            (self, Path::detect()),
            (Path::Portable, _)
                | (Path::Avx2Fma, Path::Avx2Fma | Path::Avx512)
                | (Path::Avx512, Path::Avx512)
        )
    }
}

/// Steps of the inner dimension per pass over C's tiles. With the weight gradient's inner
/// dimension (the batch, 1024 rows) this keeps the slices of A and B that a pass reads in L1
/// (`KC * (64 + 64) * 4` bytes = 32 KiB at KC = 64). Blocking does not change any result (see the
/// module comment).
const KC: usize = 64;

/// `C (m x n) = A B`, or `C += A B` when `accumulate`, where `A(i, t) = a[i * rsa + t * csa]`
/// (any strides: `(1, m)` reads A transposed), B is `k x n` row-major and contiguous, C is
/// `m x n` row-major and contiguous. The fast path needs `n` a multiple of 8 (else SGEMM).
#[allow(clippy::too_many_arguments)]
pub fn gemm(
    path: Path,
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    accumulate: bool,
    c: &mut [f32],
) {
    if m == 0 || n == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    {
        let avx512 = path == Path::Avx512 && n.is_multiple_of(16);
        if path != Path::Portable && n.is_multiple_of(8) {
            assert!(path.available(), "{path:?} is not available on this CPU");
            // The extents the kernel reads and writes lie inside the slices.
            assert!(k == 0 || (m - 1) * rsa + (k - 1) * csa < a.len());
            assert!(k * n <= b.len());
            assert!(m * n <= c.len());
            // SAFETY: the CPU has AVX2 and FMA (asserted); every index the kernel forms is
            // `i * rsa + t * csa` (i < m, t < k) into `a`, `t * n + j` (j < n) into `b` and
            // `i * n + j` into `c`, all in bounds by the asserts above; `c` is exclusively
            // borrowed, so it aliases neither `a` nor `b`.
            unsafe {
                if avx512 {
                    x86::gemm512(
                        m,
                        k,
                        n,
                        a.as_ptr(),
                        rsa,
                        csa,
                        b.as_ptr(),
                        c.as_mut_ptr(),
                        accumulate,
                    );
                } else {
                    x86::gemm(
                        m,
                        k,
                        n,
                        a.as_ptr(),
                        rsa,
                        csa,
                        b.as_ptr(),
                        c.as_mut_ptr(),
                        accumulate,
                    );
                }
            }
            return;
        }
    }
    let _ = path;
    sgemm(
        m,
        k,
        n,
        a,
        (rsa, csa),
        b,
        (n, 1),
        if accumulate { 1.0 } else { 0.0 },
        c,
    );
}

/// `C (m x n) = X Y^T` with X `m x k` and Y `n x k`, both row-major and contiguous: one dot
/// product of two contiguous rows per element, for outputs narrower than a register (the
/// actor's 4 action means, the critic's value), where [`gemm`]'s tiles would be mostly empty.
pub fn gemm_nt(path: Path, m: usize, k: usize, n: usize, x: &[f32], y: &[f32], c: &mut [f32]) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(m * k <= x.len());
    assert!(n * k <= y.len());
    assert!(m * n <= c.len());
    #[cfg(target_arch = "x86_64")]
    {
        if path != Path::Portable {
            // AVX-512 CPUs run the AVX2 kernel here: the outputs are narrower than a register.
            assert!(path.available(), "{path:?} is not available on this CPU");
            // SAFETY: the CPU has AVX2 and FMA (asserted); the kernel reads `x[i * k + p]`,
            // `y[j * k + p]` and writes `c[i * n + j]` for i < m, j < n, p < k, in bounds by the
            // asserts above; `c` is exclusively borrowed.
            unsafe { x86::gemm_nt(m, k, n, x.as_ptr(), y.as_ptr(), c.as_mut_ptr()) };
            return;
        }
    }
    let _ = path;
    sgemm(m, k, n, x, (k, 1), y, (1, k), 0.0, c);
}

/// `C (m x n) = alpha * A (m x k) * B (k x n) + beta * C` through `matrixmultiply`, with
/// explicit strides (row, column); C is row-major and contiguous.
#[allow(clippy::too_many_arguments)]
pub(crate) fn sgemm(
    m: usize,
    k: usize,
    n: usize,
    a: &[f32],
    (rsa, csa): (usize, usize),
    b: &[f32],
    (rsb, csb): (usize, usize),
    beta: f32,
    c: &mut [f32],
) {
    if m == 0 || n == 0 {
        return;
    }
    // The extents the strides reach must lie inside the slices: this is what makes the unsafe
    // call below sound. A failure here is a bug in this crate, never outside input.
    assert!(k == 0 || (m - 1) * rsa + (k - 1) * csa < a.len());
    assert!(k == 0 || (k - 1) * rsb + (n - 1) * csb < b.len());
    assert!(m * n <= c.len());
    // SAFETY: bounds checked above; `c` is exclusively borrowed and does not alias `a` or `b`.
    unsafe {
        matrixmultiply::sgemm(
            m,
            k,
            n,
            1.0,
            a.as_ptr(),
            rsa as isize,
            csa as isize,
            b.as_ptr(),
            rsb as isize,
            csb as isize,
            beta,
            c.as_mut_ptr(),
            n as isize,
            1,
        );
    }
}

#[cfg(target_arch = "x86_64")]
mod x86 {
    use super::KC;
    use std::arch::x86_64::*;

    /// Rows of C per tile.
    const MR: usize = 6;

    /// The tile `C[0..R, 0..8V] (+)= sum_{t < kc} A(r, t) B[t, 0..8V]`, with
    /// `A(r, t) = a[r * rsa + t * csa]`, B's rows `ldb` apart and C's rows `ldc` apart. Loads C
    /// first when `load_c`, else starts from zero.
    ///
    /// # Safety
    /// AVX2 and FMA; the indices above (r < R, t < kc, columns < 8V) are in bounds of the
    /// allocations behind the pointers; C does not overlap A or B.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile<const R: usize, const V: usize>(
        kc: usize,
        a: *const f32,
        rsa: usize,
        csa: usize,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
        load_c: bool,
    ) {
        // SAFETY (whole body): the caller's contract above covers every offset formed here.
        unsafe {
            let mut acc = [[_mm256_setzero_ps(); V]; R];
            if load_c {
                for (r, row) in acc.iter_mut().enumerate() {
                    for (v, x) in row.iter_mut().enumerate() {
                        *x = _mm256_loadu_ps(c.add(r * ldc + 8 * v));
                    }
                }
            }
            for t in 0..kc {
                let bp = b.add(t * ldb);
                let mut bv = [_mm256_setzero_ps(); V];
                for (v, x) in bv.iter_mut().enumerate() {
                    *x = _mm256_loadu_ps(bp.add(8 * v));
                }
                let ap = a.add(t * csa);
                for (r, row) in acc.iter_mut().enumerate() {
                    let ar = _mm256_broadcast_ss(&*ap.add(r * rsa));
                    for (x, bx) in row.iter_mut().zip(&bv) {
                        *x = _mm256_fmadd_ps(ar, *bx, *x);
                    }
                }
            }
            for (r, row) in acc.iter().enumerate() {
                for (v, x) in row.iter().enumerate() {
                    _mm256_storeu_ps(c.add(r * ldc + 8 * v), *x);
                }
            }
        }
    }

    /// One tile of `r` rows (1..=6) and `v` registers (1 or 2) of columns.
    ///
    /// # Safety
    /// As [`tile`].
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile_dyn(
        r: usize,
        v: usize,
        kc: usize,
        a: *const f32,
        rsa: usize,
        csa: usize,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
        load_c: bool,
    ) {
        // SAFETY: the caller's contract is [`tile`]'s, for the R and V chosen here.
        unsafe {
            match (r, v) {
                (6, 2) => tile::<6, 2>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (5, 2) => tile::<5, 2>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (4, 2) => tile::<4, 2>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (3, 2) => tile::<3, 2>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (2, 2) => tile::<2, 2>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (1, 2) => tile::<1, 2>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (6, 1) => tile::<6, 1>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (5, 1) => tile::<5, 1>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (4, 1) => tile::<4, 1>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (3, 1) => tile::<3, 1>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (2, 1) => tile::<2, 1>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                (1, 1) => tile::<1, 1>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),
                _ => unreachable!("tile {r} x {v}"),
            }
        }
    }

    /// [`super::gemm`]'s fast path: C (m x n, n a multiple of 8) `(+)= A B`.
    ///
    /// # Safety
    /// AVX2 and FMA; `a[i * rsa + t * csa]`, `b[t * n + j]`, `c[i * n + j]` in bounds for
    /// i < m, t < k, j < n; C overlaps neither A nor B.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn gemm(
        m: usize,
        k: usize,
        n: usize,
        a: *const f32,
        rsa: usize,
        csa: usize,
        b: *const f32,
        c: *mut f32,
        accumulate: bool,
    ) {
        debug_assert!(n.is_multiple_of(8));
        // SAFETY: the caller's contract is `blocked`'s, with 8-float tiles of up to 2 registers.
        unsafe {
            blocked(m, k, n, a, rsa, csa, b, c, accumulate, 8, 2, tile_dyn);
        }
    }

    /// A tile kernel: `(r, v, kc, a, rsa, csa, b, ldb, c, ldc, load_c)`, as [`tile_dyn`].
    type TileFn = unsafe fn(
        usize,
        usize,
        usize,
        *const f32,
        usize,
        usize,
        *const f32,
        usize,
        *mut f32,
        usize,
        bool,
    );

    /// The blocking both drivers share: C (m x n) `(+)= A B` in passes of [`KC`] steps of the
    /// inner dimension, each over tiles of [`MR`] rows and `v <= max_v` registers of `lanes`
    /// floats, computed by `tile(r, v, kc, a, rsa, csa, b, ldb, c, ldc, load_c)`. Inlined into
    /// each `#[target_feature]` driver, so the tile kernels compile with its features.
    ///
    /// # Safety
    /// `a[i * rsa + t * csa]`, `b[t * n + j]`, `c[i * n + j]` in bounds for i < m, t < k, j < n;
    /// C overlaps neither A nor B; n a multiple of `lanes`; `tile` is sound for every tile of
    /// that shape (its own CPU features present).
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn blocked(
        m: usize,
        k: usize,
        n: usize,
        a: *const f32,
        rsa: usize,
        csa: usize,
        b: *const f32,
        c: *mut f32,
        accumulate: bool,
        lanes: usize,
        max_v: usize,
        tile: TileFn,
    ) {
        // SAFETY: each tile below covers rows i0..i0+r < m, columns j0..j0+lanes*v <= n and
        // steps t0..t0+kc <= k, so its offsets are within the caller's bounds.
        unsafe {
            if k == 0 {
                if !accumulate {
                    for i in 0..m * n {
                        *c.add(i) = 0.0;
                    }
                }
                return;
            }
            let mut t0 = 0;
            while t0 < k {
                let kc = KC.min(k - t0);
                let load_c = accumulate || t0 > 0;
                let mut i0 = 0;
                while i0 < m {
                    let r = MR.min(m - i0);
                    let mut j0 = 0;
                    while j0 < n {
                        let v = ((n - j0) / lanes).min(max_v);
                        tile(
                            r,
                            v,
                            kc,
                            a.add(i0 * rsa + t0 * csa),
                            rsa,
                            csa,
                            b.add(t0 * n + j0),
                            n,
                            c.add(i0 * n + j0),
                            n,
                            load_c,
                        );
                        j0 += lanes * v;
                    }
                    i0 += r;
                }
                t0 += kc;
            }
        }
    }

    /// [`tile`] with 16-float registers: `C[0..R, 0..16V] (+)= sum_{t < kc} A(r, t) B[t, 0..16V]`.
    /// At R = 6, V = 4 (a 64-wide output) that is 24 accumulators of the 32 registers.
    ///
    /// # Safety
    /// AVX-512F; as [`tile`] with columns < 16V.
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile512<const R: usize, const V: usize>(
        kc: usize,
        a: *const f32,
        rsa: usize,
        csa: usize,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
        load_c: bool,
    ) {
        // SAFETY (whole body): the caller's contract above covers every offset formed here.
        unsafe {
            let mut acc = [[_mm512_setzero_ps(); V]; R];
            if load_c {
                for (r, row) in acc.iter_mut().enumerate() {
                    for (v, x) in row.iter_mut().enumerate() {
                        *x = _mm512_loadu_ps(c.add(r * ldc + 16 * v));
                    }
                }
            }
            for t in 0..kc {
                let bp = b.add(t * ldb);
                let mut bv = [_mm512_setzero_ps(); V];
                for (v, x) in bv.iter_mut().enumerate() {
                    *x = _mm512_loadu_ps(bp.add(16 * v));
                }
                let ap = a.add(t * csa);
                for (r, row) in acc.iter_mut().enumerate() {
                    let ar = _mm512_set1_ps(*ap.add(r * rsa));
                    for (x, bx) in row.iter_mut().zip(&bv) {
                        *x = _mm512_fmadd_ps(ar, *bx, *x);
                    }
                }
            }
            for (r, row) in acc.iter().enumerate() {
                for (v, x) in row.iter().enumerate() {
                    _mm512_storeu_ps(c.add(r * ldc + 16 * v), *x);
                }
            }
        }
    }

    /// One [`tile512`] of `r` rows (1..=6) and `v` registers (1..=4) of columns.
    ///
    /// # Safety
    /// As [`tile512`].
    #[inline(always)]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile512_dyn(
        r: usize,
        v: usize,
        kc: usize,
        a: *const f32,
        rsa: usize,
        csa: usize,
        b: *const f32,
        ldb: usize,
        c: *mut f32,
        ldc: usize,
        load_c: bool,
    ) {
        macro_rules! go {
            ($($r:literal),*; $v:literal) => {
                match r {
                    $($r => tile512::<$r, $v>(kc, a, rsa, csa, b, ldb, c, ldc, load_c),)*
                    _ => unreachable!("tile {r} x {}", $v),
                }
            };
        }
        // SAFETY: the caller's contract is [`tile512`]'s, for the R and V chosen here.
        unsafe {
            match v {
                4 => go!(6, 5, 4, 3, 2, 1; 4),
                3 => go!(6, 5, 4, 3, 2, 1; 3),
                2 => go!(6, 5, 4, 3, 2, 1; 2),
                _ => go!(6, 5, 4, 3, 2, 1; 1),
            }
        }
    }

    /// [`super::gemm`]'s AVX-512 path: C (m x n, n a multiple of 16) `(+)= A B`, in tiles of 6
    /// rows and up to 64 columns.
    ///
    /// # Safety
    /// AVX-512F; as [`gemm`], with n a multiple of 16.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn gemm512(
        m: usize,
        k: usize,
        n: usize,
        a: *const f32,
        rsa: usize,
        csa: usize,
        b: *const f32,
        c: *mut f32,
        accumulate: bool,
    ) {
        debug_assert!(n.is_multiple_of(16));
        // SAFETY: the caller's contract is `blocked`'s, with 16-float tiles of up to 4
        // registers (AVX-512F present, as this function's contract says).
        unsafe {
            blocked(m, k, n, a, rsa, csa, b, c, accumulate, 16, 4, tile512_dyn);
        }
    }

    /// Sum of the 8 lanes, in a fixed order.
    #[target_feature(enable = "avx2,fma")]
    #[inline]
    fn hsum(x: __m256) -> f32 {
        let s = _mm_add_ps(_mm256_castps256_ps128(x), _mm256_extractf128_ps(x, 1));
        let s = _mm_add_ps(s, _mm_movehl_ps(s, s));
        let s = _mm_add_ss(s, _mm_shuffle_ps(s, s, 0b01));
        _mm_cvtss_f32(s)
    }

    /// `C[i, j0..j0+J] = X[i] . Y[j0 + j]` for one row of X, J outputs at a time.
    ///
    /// # Safety
    /// AVX2 and FMA; `x[0..k]`, `y[j * k..(j + 1) * k]` (j < J) and `c[0..J]` in bounds.
    #[inline(always)]
    unsafe fn dot_tile<const J: usize>(k: usize, x: *const f32, y: *const f32, c: *mut f32) {
        // SAFETY (whole body): the offsets are p < k into x and j * k + p into y, j < J.
        unsafe {
            let mut acc = [_mm256_setzero_ps(); J];
            let mut p = 0;
            while p + 8 <= k {
                let xv = _mm256_loadu_ps(x.add(p));
                for (j, s) in acc.iter_mut().enumerate() {
                    *s = _mm256_fmadd_ps(xv, _mm256_loadu_ps(y.add(j * k + p)), *s);
                }
                p += 8;
            }
            for (j, s) in acc.iter().enumerate() {
                let mut d = hsum(*s);
                for q in p..k {
                    d = (*x.add(q)).mul_add(*y.add(j * k + q), d);
                }
                *c.add(j) = d;
            }
        }
    }

    /// [`super::gemm_nt`]'s fast path.
    ///
    /// # Safety
    /// AVX2 and FMA; `x[0..m * k]`, `y[0..n * k]`, `c[0..m * n]` in bounds; C overlaps neither.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn gemm_nt(
        m: usize,
        k: usize,
        n: usize,
        x: *const f32,
        y: *const f32,
        c: *mut f32,
    ) {
        // SAFETY: each call covers row i < m and outputs j0..j0+J <= n.
        unsafe {
            for i in 0..m {
                let xi = x.add(i * k);
                let ci = c.add(i * n);
                let mut j0 = 0;
                while j0 < n {
                    let yj = y.add(j0 * k);
                    match n - j0 {
                        1 => dot_tile::<1>(k, xi, yj, ci.add(j0)),
                        2 => dot_tile::<2>(k, xi, yj, ci.add(j0)),
                        3 => dot_tile::<3>(k, xi, yj, ci.add(j0)),
                        _ => dot_tile::<4>(k, xi, yj, ci.add(j0)),
                    }
                    j0 += 4.min(n - j0);
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mission::rng::Pcg64;

    fn paths() -> Vec<Path> {
        [Path::Avx512, Path::Avx2Fma, Path::Portable]
            .into_iter()
            .filter(|p| p.available())
            .collect()
    }

    fn rand(rng: &mut Pcg64, n: usize) -> Vec<f32> {
        (0..n).map(|_| rng.normal() as f32).collect()
    }

    /// `C = A B` in f64, A with strides.
    fn reference(
        m: usize,
        k: usize,
        n: usize,
        a: &[f32],
        (rsa, csa): (usize, usize),
        b: &[f32],
    ) -> Vec<f64> {
        let mut c = vec![0.0f64; m * n];
        for i in 0..m {
            for t in 0..k {
                let x = a[i * rsa + t * csa] as f64;
                for j in 0..n {
                    c[i * n + j] += x * b[t * n + j] as f64;
                }
            }
        }
        c
    }

    fn close(got: &[f32], want: &[f64], k: usize, what: &str) {
        // Each element is a sum of k products of N(0, 1) values: its rounding error grows like
        // sqrt(k) ulps of the magnitudes involved.
        let tol = 1e-5 * (k as f64 + 1.0);
        for (i, (g, w)) in got.iter().zip(want).enumerate() {
            assert!(
                (*g as f64 - w).abs() <= tol * (1.0 + w.abs()),
                "{what}: element {i}: {g} vs {w}"
            );
        }
    }

    const SHAPES: [(usize, usize, usize); 11] = [
        (1, 64, 64),
        (7, 33, 64),
        (13, 42, 64),
        (128, 64, 64),
        (1021, 64, 64),
        (5, 4, 64),
        (11, 1, 8),
        (3, 5, 24),
        (6, 0, 16),
        (9, 17, 80),
        (2, 7, 48),
    ];

    #[test]
    fn gemm_matches_reference() {
        let mut rng = Pcg64::new(11, 0);
        for path in paths() {
            for &(m, k, n) in &SHAPES {
                let a = rand(&mut rng, m * k);
                let b = rand(&mut rng, k * n);
                let want = reference(m, k, n, &a, (k, 1), &b);
                let mut c = vec![f32::NAN; m * n];
                gemm(path, m, k, n, &a, (k, 1), &b, false, &mut c);
                close(&c, &want, k, &format!("{path:?} {m}x{k}x{n}"));
                // Against the naive loop too (the oracle the MLP tests use).
                let mut naive = vec![0.0; m * n];
                crate::nn::mlp::matmul_naive(m, k, n, &a, &b, &mut naive);
                let naive: Vec<f64> = naive.iter().map(|&x| x as f64).collect();
                close(&c, &naive, k, &format!("{path:?} {m}x{k}x{n} vs naive"));
            }
        }
    }

    /// `C += A^T B` (the weight gradient), with an inner dimension longer than [`KC`] and not a
    /// multiple of it, and a C that is not zero before.
    #[test]
    fn gemm_transposed_accumulates() {
        let mut rng = Pcg64::new(12, 0);
        for path in paths() {
            for &(rows, fan_in, fan_out) in &[
                (1024, 64, 64),
                (1023, 33, 64),
                (300, 42, 64),
                (129, 4, 64),
                (65, 1, 64),
                (7, 9, 8),
                (1, 3, 16),
            ] {
                // A is [rows, fan_in]; C = A^T B is [fan_in, fan_out].
                let a = rand(&mut rng, rows * fan_in);
                let b = rand(&mut rng, rows * fan_out);
                let c0 = rand(&mut rng, fan_in * fan_out);
                let mut want = reference(fan_in, rows, fan_out, &a, (1, fan_in), &b);
                for (w, c) in want.iter_mut().zip(&c0) {
                    *w += *c as f64;
                }
                let mut c = c0.clone();
                gemm(
                    path,
                    fan_in,
                    rows,
                    fan_out,
                    &a,
                    (1, fan_in),
                    &b,
                    true,
                    &mut c,
                );
                close(
                    &c,
                    &want,
                    rows,
                    &format!("{path:?} {rows}x{fan_in}x{fan_out}"),
                );
            }
        }
    }

    #[test]
    fn gemm_nt_matches_reference() {
        let mut rng = Pcg64::new(13, 0);
        for path in paths() {
            for &(m, k, n) in &[
                (1, 64, 4),
                (7, 64, 1),
                (1025, 64, 4),
                (9, 13, 3),
                (5, 3, 6),
                (4, 64, 64),
            ] {
                let x = rand(&mut rng, m * k);
                let y = rand(&mut rng, n * k);
                // Y^T as a k x n row-major matrix for the reference.
                let mut yt = vec![0.0; k * n];
                for j in 0..n {
                    for p in 0..k {
                        yt[p * n + j] = y[j * k + p];
                    }
                }
                let want = reference(m, k, n, &x, (k, 1), &yt);
                let mut c = vec![f32::NAN; m * n];
                gemm_nt(path, m, k, n, &x, &y, &mut c);
                close(&c, &want, k, &format!("{path:?} {m}x{k}x{n}"));
            }
        }
    }

    /// A row's result does not depend on the rows around it (the rollout splits its batch).
    #[test]
    fn rows_do_not_depend_on_the_batch() {
        let mut rng = Pcg64::new(14, 0);
        let (m, k, n) = (23, 42, 64);
        let a = rand(&mut rng, m * k);
        let b = rand(&mut rng, k * n);
        for path in paths() {
            let mut whole = vec![0.0; m * n];
            gemm(path, m, k, n, &a, (k, 1), &b, false, &mut whole);
            for i in 0..m {
                let mut one = vec![0.0; n];
                gemm(path, 1, k, n, &a[i * k..], (k, 1), &b, false, &mut one);
                assert_eq!(&whole[i * n..(i + 1) * n], &one[..], "{path:?} row {i}");
            }
        }
    }
}
