//! Small dense products of the model's hot loops, over column-major
//! matrices whose rows are padded to a multiple of 8: matrix-vector
//! products ([`gemv_padded`], [`Dense`]) and the matrix product of
//! [`Padded`], each with an AVX2/FMA path chosen at run time (a portable
//! fallback elsewhere).

use nalgebra::DMatrix;

/// A column-major matrix with its rows padded to `stride` (zeros), for
/// [`gemv_padded`].
pub(crate) fn padded(m: &DMatrix<f64>, stride: usize) -> Vec<f64> {
    let rows = m.nrows();
    let mut v = Vec::with_capacity(stride * m.ncols());
    for col in m.as_slice().chunks_exact(rows.max(1)) {
        v.extend_from_slice(col);
        v.resize(v.len() + stride - rows, 0.0);
    }
    v.resize(stride * m.ncols(), 0.0);
    v
}

/// A small matrix kept padded for [`gemv_padded`].
#[derive(Clone, Debug)]
pub(crate) struct Dense {
    m: Vec<f64>,
    stride: usize,
    rows: usize,
    zeros: Vec<f64>,
}

impl Dense {
    pub(crate) fn new(m: &DMatrix<f64>) -> Self {
        let stride = m.nrows().div_ceil(8) * 8;
        Self {
            m: padded(m, stride),
            stride,
            rows: m.nrows(),
            zeros: vec![0.0; stride],
        }
    }

    /// `y[..rows] = M x`.
    #[inline]
    pub(crate) fn apply(&self, x: &[f64], y: &mut [f64]) {
        if self.stride <= 16 {
            gemv_small(&self.m, self.stride, x, &mut y[..self.rows]);
        } else {
            gemv_padded(&self.m, self.stride, x, &self.zeros, &mut y[..self.rows]);
        }
    }
}

/// Whether the CPU has AVX2 and FMA (detected once, then cached by std).
#[cfg(target_arch = "x86_64")]
#[inline]
fn avx2_fma() -> bool {
    std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
}

/// `y = M x` for a matrix of at most 16 rows (`stride` 8 or 16): one pass
/// over the columns with the sums in registers (the fine step's 9 x 9).
#[allow(unsafe_code)]
fn gemv_small(m: &[f64], stride: usize, x: &[f64], y: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if avx2_fma() {
            // SAFETY: the CPU supports AVX2 and FMA, checked just above.
            unsafe { gemv_small_avx2(m, stride, x, y) };
            return;
        }
    }
    gemv_small_blocks(m, stride, x, y, |a, b, acc| a * b + acc);
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn gemv_small_avx2(m: &[f64], stride: usize, x: &[f64], y: &mut [f64]) {
    gemv_small_blocks(m, stride, x, y, f64::mul_add);
}

#[allow(clippy::inline_always)] // as gemv_blocks
#[inline(always)]
fn gemv_small_blocks(
    m: &[f64],
    stride: usize,
    x: &[f64],
    y: &mut [f64],
    fma: impl Fn(f64, f64, f64) -> f64 + Copy,
) {
    #[allow(clippy::inline_always)]
    #[inline(always)]
    fn one<const B: usize>(
        m: &[f64],
        x: &[f64],
        y: &mut [f64],
        fma: impl Fn(f64, f64, f64) -> f64,
    ) {
        let mut acc = [0.0f64; B];
        for (col, &xj) in m.chunks_exact(B).zip(x) {
            for k in 0..B {
                acc[k] = fma(col[k], xj, acc[k]);
            }
        }
        // Element by element: `copy_from_slice` calls memcpy for a few values.
        for (o, a) in y.iter_mut().zip(acc) {
            *o = a;
        }
    }
    if stride == 8 {
        one::<8>(m, x, y, fma);
    } else {
        one::<16>(m, x, y, fma);
    }
}

/// `y = c + M x` for a column-major `M` whose rows are padded to `stride`
/// (a multiple of 8), `c` at least `stride` long, `y` as many rows as are
/// wanted (up to `stride`): blocks of rows
/// whose sums stay in registers across the columns; AVX2 and FMA where the
/// CPU has them.
#[allow(unsafe_code)]
#[inline]
pub(crate) fn gemv_padded(m: &[f64], stride: usize, x: &[f64], c: &[f64], y: &mut [f64]) {
    #[cfg(target_arch = "x86_64")]
    {
        if avx2_fma() {
            // SAFETY: the CPU supports AVX2 and FMA, checked just above.
            unsafe { gemv_padded_avx2(m, stride, x, c, y) };
            return;
        }
    }
    gemv_padded_plain(m, stride, x, c, y);
}

// Out of line: keeps the dispatching entry point small.
#[inline(never)]
fn gemv_padded_plain(m: &[f64], stride: usize, x: &[f64], c: &[f64], y: &mut [f64]) {
    gemv_blocks(m, stride, x, c, y, |a, b, acc| a * b + acc);
}

// Inlined into the AVX2 entry point so that it is compiled with AVX2/FMA.
#[allow(clippy::inline_always)]
#[inline(always)]
fn gemv_blocks(
    m: &[f64],
    stride: usize,
    x: &[f64],
    c: &[f64],
    y: &mut [f64],
    fma: impl Fn(f64, f64, f64) -> f64 + Copy,
) {
    // One pass over the columns per block: 32 rows while they fill it, then
    // 16, then 8.
    let mut rb = 0;
    while rb + 32 <= stride && rb + 32 <= y.len() {
        block::<32>(m, stride, rb, x, c, y, fma);
        rb += 32;
    }
    if rb + 16 <= stride && rb + 8 < y.len() {
        block::<16>(m, stride, rb, x, c, y, fma);
        rb += 16;
    }
    while rb + 8 <= stride && rb < y.len() {
        block::<8>(m, stride, rb, x, c, y, fma);
        rb += 8;
    }
}

#[allow(clippy::inline_always)] // as gemv_blocks
#[inline(always)]
fn block<const B: usize>(
    m: &[f64],
    stride: usize,
    rb: usize,
    x: &[f64],
    c: &[f64],
    y: &mut [f64],
    fma: impl Fn(f64, f64, f64) -> f64,
) {
    let mut acc = [0.0f64; B];
    acc.copy_from_slice(&c[rb..rb + B]);
    for (col, &xj) in m.chunks_exact(stride).zip(x) {
        let col = &col[rb..rb + B];
        for k in 0..B {
            acc[k] = fma(col[k], xj, acc[k]);
        }
    }
    // The last block may be cut short by `y` (an unpadded output).
    let end = (rb + B).min(y.len());
    for (o, a) in y[rb..end].iter_mut().zip(acc) {
        *o = a;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
fn gemv_padded_avx2(m: &[f64], stride: usize, x: &[f64], c: &[f64], y: &mut [f64]) {
    gemv_blocks(m, stride, x, c, y, f64::mul_add);
}

/// A small dense matrix, column-major, its rows padded with zeros to a
/// multiple of 8: the operand of [`Padded::mul_into`], a product kernel for the
/// sizes of the exact method (about 20 x 20), where a general GEMM spends
/// more on packing than on arithmetic.
#[derive(Clone, Debug, PartialEq)]
pub(crate) struct Padded {
    pub rows: usize,
    pub cols: usize,
    pub stride: usize,
    pub v: Vec<f64>,
}

impl Padded {
    pub(crate) fn at(&self, i: usize, j: usize) -> f64 {
        self.v[j * self.stride + i]
    }

    pub(crate) fn to_dmatrix(&self) -> DMatrix<f64> {
        DMatrix::from_fn(self.rows, self.cols, |i, j| self.at(i, j))
    }

    pub(crate) fn from_dmatrix(m: &DMatrix<f64>) -> Self {
        let stride = m.nrows().div_ceil(8) * 8;
        Self {
            rows: m.nrows(),
            cols: m.ncols(),
            stride,
            v: padded(m, stride),
        }
    }

    pub(crate) fn fill_row(&mut self, r: usize, c: f64) {
        for j in 0..self.cols {
            self.v[j * self.stride + r] = c;
        }
    }

    /// Row `to` becomes a copy of row `from`.
    pub(crate) fn copy_row(&mut self, from: usize, to: usize) {
        for j in 0..self.cols {
            self.v[j * self.stride + to] = self.v[j * self.stride + from];
        }
    }

    /// `[self; bottom]` (same columns), column-major with the rows padded
    /// to `stride`, for [`gemv_padded`].
    pub(crate) fn stack(&self, bottom: &Padded, stride: usize) -> Vec<f64> {
        let (rt, rb) = (self.rows, bottom.rows);
        assert!(self.cols == bottom.cols && rt + rb <= stride);
        // Each value written once (this is kept memory, touched first here).
        let mut v = Vec::with_capacity(stride * self.cols);
        for j in 0..self.cols {
            v.extend_from_slice(&self.v[j * self.stride..j * self.stride + rt]);
            v.extend_from_slice(&bottom.v[j * bottom.stride..j * bottom.stride + rb]);
            v.resize((j + 1) * stride, 0.0);
        }
        v
    }

    /// `self += c I` (square).
    pub(crate) fn add_diagonal(&mut self, c: f64) {
        for i in 0..self.rows.min(self.cols) {
            self.v[i * self.stride + i] += c;
        }
    }

    /// `self * c` in place.
    pub(crate) fn scale(&mut self, c: f64) {
        self.v.iter_mut().for_each(|x| *x *= c);
    }

    /// `self += c * o` (same shape).
    pub(crate) fn axpy(&mut self, c: f64, o: &Padded) {
        assert_eq!((self.rows, self.cols), (o.rows, o.cols));
        for (x, y) in self.v.iter_mut().zip(&o.v) {
            *x += c * y;
        }
    }

    /// `out = self * o`.
    #[allow(unsafe_code)]
    pub(crate) fn mul_into(&self, o: &Padded, out: &mut Padded) {
        assert!(o.rows == self.cols && out.rows == self.rows && out.cols == o.cols);
        #[cfg(target_arch = "x86_64")]
        {
            if avx2_fma() {
                // SAFETY: the CPU supports AVX2 and FMA, checked just above.
                unsafe { gemm_avx2(self, o, out) };
                return;
            }
        }
        gemm_blocks(self, o, out, |a, b, acc| a * b + acc);
    }
}

/// The portable product: a column at a time, in blocks of 8 rows whose
/// sums stay in registers along the inner dimension.
fn gemm_blocks(
    lhs: &Padded,
    rhs: &Padded,
    out: &mut Padded,
    fma: impl Fn(f64, f64, f64) -> f64 + Copy,
) {
    for col in 0..rhs.cols {
        gemm_col(lhs, rhs, out, col, fma);
    }
}

/// Column `col` of `out = lhs * rhs`.
#[allow(clippy::inline_always)] // as gemv_blocks
#[inline(always)]
fn gemm_col(
    lhs: &Padded,
    rhs: &Padded,
    out: &mut Padded,
    col: usize,
    fma: impl Fn(f64, f64, f64) -> f64 + Copy,
) {
    let (inner, stride) = (lhs.cols, lhs.stride);
    let x = &rhs.v[col * rhs.stride..col * rhs.stride + inner];
    for rb in (0..stride).step_by(8) {
        let mut acc = [0.0f64; 8];
        for (lc, &xk) in lhs.v.chunks_exact(stride).zip(x) {
            let lc = &lc[rb..rb + 8];
            for i in 0..8 {
                acc[i] = fma(lc[i], xk, acc[i]);
            }
        }
        let o = col * out.stride + rb;
        out.v[o..o + 8].copy_from_slice(&acc);
    }
}

/// Buffers for [`Padded`] matrices, handed out and taken back: a build's
/// chain of products of the same few sizes then allocates (and faults in
/// fresh pages) only on its first use.
#[derive(Clone, Debug, Default)]
pub(crate) struct Pool {
    free: Vec<Vec<f64>>,
}

impl Pool {
    /// A zero matrix of `rows x cols`.
    pub(crate) fn zeros(&mut self, rows: usize, cols: usize) -> Padded {
        let mut m = self.overwritten(rows, cols);
        m.v.fill(0.0);
        m
    }

    /// A matrix with `f(i, j)` at every entry.
    pub(crate) fn filled(
        &mut self,
        rows: usize,
        cols: usize,
        f: impl Fn(usize, usize) -> f64,
    ) -> Padded {
        let mut m = self.zeros(rows, cols);
        for j in 0..cols {
            for i in 0..rows {
                m.v[j * m.stride + i] = f(i, j);
            }
        }
        m
    }

    /// A matrix of `rows x cols` that the caller overwrites entirely,
    /// padding included (its entries are left as they were).
    fn overwritten(&mut self, rows: usize, cols: usize) -> Padded {
        let stride = rows.div_ceil(8) * 8;
        let mut v = self.free.pop().unwrap_or_default();
        v.truncate(stride * cols);
        v.resize(stride * cols, 0.0);
        Padded {
            rows,
            cols,
            stride,
            v,
        }
    }

    /// `a * b` (the product writes every entry, the padding rows as zeros).
    pub(crate) fn mul(&mut self, a: &Padded, b: &Padded) -> Padded {
        let mut out = self.overwritten(a.rows, b.cols);
        a.mul_into(b, &mut out);
        out
    }

    /// A copy of `m` with entry `(i, j)` times `row[i] col[j]`.
    pub(crate) fn scaled(&mut self, m: &Padded, row: &[f64], col: &[f64]) -> Padded {
        let mut out = self.overwritten(m.rows, m.cols);
        let rows = &row[..m.rows];
        for ((o, src), &cj) in out
            .v
            .chunks_exact_mut(m.stride)
            .zip(m.v.chunks_exact(m.stride))
            .zip(&col[..m.cols])
        {
            let (o, pad) = o.split_at_mut(m.rows);
            for ((o, &x), &ri) in o.iter_mut().zip(src).zip(rows) {
                *o = x * ri * cj;
            }
            pad.fill(0.0);
        }
        out
    }

    /// Takes `m`'s buffer back.
    pub(crate) fn give(&mut self, m: Padded) {
        self.free.push(m.v);
    }
}

/// [`gemm_blocks`] with AVX2/FMA intrinsics: per 8 rows and 4 columns,
/// eight independent sums in registers, two loads and four broadcasts per
/// step of the inner dimension.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2,fma")]
#[allow(unsafe_code, clippy::cast_ptr_alignment)]
fn gemm_avx2(lhs: &Padded, rhs: &Padded, out: &mut Padded) {
    use std::arch::x86_64::{
        __m256d, _mm256_broadcast_sd, _mm256_fmadd_pd, _mm256_loadu_pd, _mm256_setzero_pd,
        _mm256_storeu_pd,
    };
    let (inner, stride) = (lhs.cols, lhs.stride);
    // The bounds every pointer below stays within.
    assert!(stride % 8 == 0 && out.stride == stride && rhs.rows == inner);
    assert!(lhs.v.len() >= inner * stride && out.v.len() >= rhs.cols * stride);
    assert!(rhs.v.len() >= rhs.cols.saturating_sub(1) * rhs.stride + inner);
    let (l, r, o) = (lhs.v.as_ptr(), rhs.v.as_ptr(), out.v.as_mut_ptr());
    let mut col = 0;
    while col + 4 <= rhs.cols {
        let rc = [0, 1, 2, 3].map(|c| (col + c) * rhs.stride);
        for rb in (0..stride).step_by(8) {
            // SAFETY: k < inner, rb + 8 <= stride and col + 3 < rhs.cols:
            // every offset is inside the slices checked above.
            unsafe {
                let mut acc: [__m256d; 8] = [_mm256_setzero_pd(); 8];
                for k in 0..inner {
                    let lc = l.add(k * stride + rb);
                    let (l0, l1) = (_mm256_loadu_pd(lc), _mm256_loadu_pd(lc.add(4)));
                    for c in 0..4 {
                        let x = _mm256_broadcast_sd(&*r.add(rc[c] + k));
                        acc[2 * c] = _mm256_fmadd_pd(l0, x, acc[2 * c]);
                        acc[2 * c + 1] = _mm256_fmadd_pd(l1, x, acc[2 * c + 1]);
                    }
                }
                for c in 0..4 {
                    let oc = o.add((col + c) * stride + rb);
                    _mm256_storeu_pd(oc, acc[2 * c]);
                    _mm256_storeu_pd(oc.add(4), acc[2 * c + 1]);
                }
            }
        }
        col += 4;
    }
    while col < rhs.cols {
        gemm_col(lhs, rhs, out, col, f64::mul_add);
        col += 1;
    }
}

/// Whether every value is finite: `0 * v` is NaN exactly for an infinite or
/// NaN `v`, summed in four lanes (vectorizes; `all(is_finite)` does not).
#[inline]
pub(crate) fn all_finite(v: &[f64]) -> bool {
    let mut acc = [0.0f64; 4];
    let chunks = v.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            acc[k] += c[k] * 0.0;
        }
    }
    for (k, x) in rest.iter().enumerate() {
        acc[k] += x * 0.0;
    }
    (acc[0] + acc[1] + acc[2] + acc[3]) == 0.0
}

/// `sum v_k^2` in four lanes.
#[inline]
pub(crate) fn sum_squares(v: &[f64]) -> f64 {
    let mut acc = [0.0f64; 4];
    let chunks = v.chunks_exact(4);
    let rest = chunks.remainder();
    for c in chunks {
        for k in 0..4 {
            acc[k] += c[k] * c[k];
        }
    }
    for (k, x) in rest.iter().enumerate() {
        acc[k] += x * x;
    }
    (acc[0] + acc[1]) + (acc[2] + acc[3])
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::DVector;

    #[test]
    #[allow(clippy::float_cmp)] // exact on small integers
    fn the_padded_matrix_vector_product_at_every_block_size() {
        // Strides 8..64 (blocks of 32, 16 and 8 rows), outputs shorter than
        // the stride: y = c + M x, exact on small integers.
        for rows in [1usize, 7, 9, 16, 17, 21, 24, 33, 37, 44, 57, 64] {
            let stride = rows.div_ceil(8) * 8;
            let cols = 13;
            let m = DMatrix::from_fn(rows, cols, |i, j| ((i * 3 + j * 5) % 7) as f64 - 3.0);
            let x: Vec<f64> = (0..cols).map(|j| (j % 5) as f64 - 2.0).collect();
            let c: Vec<f64> = (0..stride).map(|i| (i % 3) as f64).collect();
            let want = &m * DVector::from_column_slice(&x);
            for wanted in [rows, rows.saturating_sub(3).max(1)] {
                let mut y = vec![f64::NAN; wanted];
                gemv_padded(&padded(&m, stride), stride, &x, &c, &mut y);
                for i in 0..wanted {
                    assert_eq!(y[i], want[i] + c[i], "rows {rows}, row {i} of {wanted}");
                }
            }
        }
    }

    #[test]
    #[allow(clippy::float_cmp)] // exact on small integers
    fn a_small_dense_product_matches_nalgebra() {
        for (rows, cols) in [(1, 1), (7, 9), (8, 8), (9, 9), (13, 4), (16, 16)] {
            let m = DMatrix::from_fn(rows, cols, |i, j| ((i * 5 + j * 3) % 7) as f64 - 3.0);
            let x: Vec<f64> = (0..cols).map(|j| (j % 4) as f64 - 1.5).collect();
            let mut y = vec![f64::NAN; rows + 2];
            Dense::new(&m).apply(&x, &mut y);
            let want = &m * DVector::from_column_slice(&x);
            assert_eq!(&y[..rows], want.as_slice(), "{rows}x{cols}");
            assert!(y[rows..].iter().all(|v| v.is_nan()), "writes only its rows");
        }
    }

    #[test]
    fn padded_products_match_nalgebra() {
        for (m, k, n) in [
            (21, 21, 21),
            (21, 21, 13),
            (16, 21, 20),
            (3, 5, 1),
            (9, 9, 9),
            (8, 7, 6),
            (17, 3, 7),
            (40, 2, 3),
        ] {
            let a = DMatrix::from_fn(m, k, |i, j| ((i * 7 + j * 3) % 11) as f64 - 5.0);
            let b = DMatrix::from_fn(k, n, |i, j| ((i * 5 + j * 2) % 13) as f64 * 0.25 - 1.0);
            let mut pool = Pool::default();
            let pa = Padded::from_dmatrix(&a);
            let pb = Padded::from_dmatrix(&b);
            // A reused buffer holds anything: the product overwrites it all.
            let mut junk = Padded::from_dmatrix(&DMatrix::zeros(64, 64));
            junk.v.fill(f64::NAN);
            pool.give(junk);
            let pc = pool.mul(&pa, &pb);
            // Small integers and quarters: exact in any summation order.
            assert_eq!(pc.to_dmatrix(), &a * &b, "{m}x{k}x{n}");
            // The padding rows stay zero.
            assert!((0..n).all(|j| (m..pc.stride).all(|i| pc.at(i, j) == 0.0)));
            // The portable path (where the CPU lacks AVX2/FMA) too.
            let mut plain = pool.zeros(m, n);
            gemm_blocks(&pa, &pb, &mut plain, |x, y, acc| x * y + acc);
            assert_eq!(plain, pc, "{m}x{k}x{n}, portable");
        }
    }

    #[test]
    fn a_padded_stack_is_the_stacked_matrix_padded() {
        // Strides 8 and 16 on the parts, 8 and 16 on the stack.
        for (rt, rb, stride) in [(3, 2, 8), (9, 5, 16), (12, 4, 16)] {
            let top = DMatrix::from_fn(rt, 4, |i, j| (10 * i + j) as f64);
            let bottom = DMatrix::from_fn(rb, 4, |i, j| -((10 * i + j) as f64) - 1.0);
            let mut both = DMatrix::zeros(rt + rb, 4);
            both.rows_mut(0, rt).copy_from(&top);
            both.rows_mut(rt, rb).copy_from(&bottom);
            let stacked = Padded::from_dmatrix(&top).stack(&Padded::from_dmatrix(&bottom), stride);
            assert_eq!(stacked, padded(&both, stride));
            // And as a product: y = [top; bottom] x.
            let x = [1.0, -2.0, 0.5, 3.0];
            let mut y = vec![0.0; rt + rb];
            gemv_padded(&stacked, stride, &x, &vec![0.0; stride], &mut y);
            let want = &both * nalgebra::DVector::from_column_slice(&x);
            assert_eq!(y.as_slice(), want.as_slice());
        }
    }

    #[test]
    #[allow(clippy::float_cmp)] // exact on small integers
    fn padded_rows_fill_copy_and_scale() {
        let m = DMatrix::from_fn(11, 3, |i, j| (i * 3 + j) as f64);
        let mut p = Padded::from_dmatrix(&m);
        assert_eq!(p.to_dmatrix(), m);
        p.fill_row(2, 0.0);
        p.copy_row(4, 9);
        let row: Vec<f64> = (0..11).map(f64::from).collect();
        let mut pool = Pool::default();
        pool.give(Padded {
            v: vec![f64::NAN; 100],
            ..p.clone()
        });
        let p = pool.scaled(&p, &row, &[1.0, 2.0, 1.0]);
        for i in 0..11 {
            for j in 0..3 {
                let src = if i == 2 {
                    0.0
                } else if i == 9 {
                    m[(4, j)]
                } else {
                    m[(i, j)]
                };
                let k = if j == 1 { 2.0 * i as f64 } else { i as f64 };
                assert_eq!(p.at(i, j), src * k, "({i}, {j})");
            }
        }
        // The padding rows stay zero.
        assert!((0..3).all(|j| (11..p.stride).all(|i| p.at(i, j) == 0.0)));
    }

    #[test]
    fn finiteness_and_squares_in_lanes() {
        let mut v: Vec<f64> = (0..11).map(f64::from).collect();
        assert!(all_finite(&v));
        // Integers: every partial sum is exact.
        let want: f64 = (0..11).map(|k| f64::from(k * k)).sum();
        assert!((sum_squares(&v) - want).abs() < 1e-12);
        for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
            for at in [0, 5, 10] {
                let keep = v[at];
                v[at] = bad;
                assert!(!all_finite(&v), "{bad} at {at}");
                v[at] = keep;
            }
        }
        assert!(all_finite(&[]));
    }
}
