//! Strided read-only matrix views, the operand type of the matrix kernels.

/// A read-only view of an f32 matrix: element (i, j) is `data[i * row_stride + j * col_stride]`.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a> {
    pub(crate) data: &'a [f32],
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) row_stride: usize,
    pub(crate) col_stride: usize,
}

impl<'a> MatRef<'a> {
    /// A strided view; panics if it reaches past `data`.
    pub fn new(
        data: &'a [f32],
        rows: usize,
        cols: usize,
        row_stride: usize,
        col_stride: usize,
    ) -> Self {
        if rows > 0 && cols > 0 {
            let last = (rows - 1) * row_stride + (cols - 1) * col_stride;
            assert!(
                last < data.len(),
                "MatRef: a {rows}×{cols} view with strides ({row_stride}, {col_stride}) reaches element {last} of {}",
                data.len()
            );
        }
        Self {
            data,
            rows,
            cols,
            row_stride,
            col_stride,
        }
    }

    /// A row-major `rows × cols` matrix.
    pub fn row_major(data: &'a [f32], rows: usize, cols: usize) -> Self {
        assert_eq!(
            data.len(),
            rows * cols,
            "MatRef: {rows}×{cols} needs {} values",
            rows * cols
        );
        Self::new(data, rows, cols, cols, 1)
    }

    /// The `rows × cols` matrix held row-major in `data`, or, when `transposed`, held as its transpose (a
    /// row-major `cols × rows` array read in place).
    pub fn stored(data: &'a [f32], rows: usize, cols: usize, transposed: bool) -> Self {
        if transposed {
            Self::row_major(data, cols, rows).t()
        } else {
            Self::row_major(data, rows, cols)
        }
    }

    /// The transpose (no copy).
    pub fn t(self) -> Self {
        Self {
            data: self.data,
            rows: self.cols,
            cols: self.rows,
            row_stride: self.col_stride,
            col_stride: self.row_stride,
        }
    }

    pub fn rows(&self) -> usize {
        self.rows
    }

    pub fn cols(&self) -> usize {
        self.cols
    }

    #[inline(always)]
    pub(crate) fn at(&self, i: usize, j: usize) -> f32 {
        self.data[i * self.row_stride + j * self.col_stride]
    }
}

/// The product `a · b` in f64 of the operands as `round` maps them (the kernels' plain reference in tests).
pub(crate) fn reference(a: MatRef, b: MatRef, round: impl Fn(f32) -> f32) -> Vec<f64> {
    assert_eq!(a.cols, b.rows);
    let mut out = vec![0f64; a.rows * b.cols];
    for i in 0..a.rows {
        for j in 0..b.cols {
            out[i * b.cols + j] = (0..a.cols)
                .map(|k| round(a.at(i, k)) as f64 * round(b.at(k, j)) as f64)
                .sum();
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::MatRef;

    #[test]
    fn stored_reads_the_array_or_its_transpose() {
        let data: Vec<f32> = (0..6).map(|v| v as f32).collect();
        let plain = MatRef::stored(&data, 2, 3, false);
        let transposed = MatRef::stored(&data, 2, 3, true);
        assert_eq!((plain.rows(), plain.cols()), (2, 3));
        assert_eq!((transposed.rows(), transposed.cols()), (2, 3));
        for i in 0..2 {
            for j in 0..3 {
                assert_eq!(plain.at(i, j), data[i * 3 + j]);
                // held as the 3 × 2 array whose (j, i) element is (i, j)
                assert_eq!(transposed.at(i, j), data[j * 2 + i]);
            }
        }
    }
}
