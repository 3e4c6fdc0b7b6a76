//! Row-major matrix products on the `gemm` crate, behind a safe, length-checked call.

/// How a stored row-major matrix enters the product.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Op {
    /// As stored: an `r × c` operand is stored `r × c`.
    N,
    /// Transposed: an `r × c` operand is stored `c × r`.
    T,
}

/// `C[m×n] = (accumulate ? C : 0) + op(A)[m×k] · op(B)[k×n]`, all row-major and contiguous,
/// on the calling thread (callers parallelise over samples).
///
/// # Panics
/// If a slice is shorter than its shape needs (a programming error, never data).
#[allow(clippy::too_many_arguments)]
pub fn matmul(
    m: usize,
    n: usize,
    k: usize,
    a: &[f32],
    op_a: Op,
    b: &[f32],
    op_b: Op,
    c: &mut [f32],
    accumulate: bool,
) {
    let fits = |len: usize, r: usize, c: usize| r.checked_mul(c).is_some_and(|need| len >= need);
    assert!(fits(a.len(), m, k), "matmul: A has {} < {m}×{k}", a.len());
    assert!(fits(b.len(), k, n), "matmul: B has {} < {k}×{n}", b.len());
    assert!(fits(c.len(), m, n), "matmul: C has {} < {m}×{n}", c.len());
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            c[..m * n].fill(0.0);
        }
        return;
    }
    // (column stride, row stride) of each operand in elements.
    let (a_cs, a_rs) = match op_a {
        Op::N => (1, k as isize),
        Op::T => (m as isize, 1),
    };
    let (b_cs, b_rs) = match op_b {
        Op::N => (1, n as isize),
        Op::T => (k as isize, 1),
    };
    raw_gemm(m, n, k, c, a, a_cs, a_rs, b, b_cs, b_rs, accumulate);
}

#[allow(unsafe_code, clippy::too_many_arguments)]
fn raw_gemm(
    m: usize,
    n: usize,
    k: usize,
    c: &mut [f32],
    a: &[f32],
    a_cs: isize,
    a_rs: isize,
    b: &[f32],
    b_cs: isize,
    b_rs: isize,
    accumulate: bool,
) {
    // SAFETY: `matmul` checked that A holds m·k, B k·n and C m·n elements, and the strides
    // above address exactly those elements (row-major or its transpose); C is a unique borrow
    // that aliases neither input.
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            1,
            n as isize,
            accumulate,
            a.as_ptr(),
            a_cs,
            a_rs,
            b.as_ptr(),
            b_cs,
            b_rs,
            1.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{assert_close, rand_vec};

    fn naive(m: usize, n: usize, k: usize, a: &[f32], ta: Op, b: &[f32], tb: Op) -> Vec<f32> {
        let mut c = vec![0f32; m * n];
        for i in 0..m {
            for j in 0..n {
                let mut s = 0f32;
                for l in 0..k {
                    let x = if ta == Op::N {
                        a[i * k + l]
                    } else {
                        a[l * m + i]
                    };
                    let y = if tb == Op::N {
                        b[l * n + j]
                    } else {
                        b[j * k + l]
                    };
                    s += x * y;
                }
                c[i * n + j] = s;
            }
        }
        c
    }

    #[test]
    fn all_four_transpositions_match_the_naive_product() {
        let (m, n, k) = (7, 5, 11);
        let a = rand_vec(m * k, 1.0, 1);
        let b = rand_vec(k * n, 1.0, 2);
        for ta in [Op::N, Op::T] {
            for tb in [Op::N, Op::T] {
                let want = naive(m, n, k, &a, ta, &b, tb);
                let mut c = vec![0f32; m * n];
                matmul(m, n, k, &a, ta, &b, tb, &mut c, false);
                assert_close(&format!("{ta:?}{tb:?}"), &c, &want, 1e-5);
                // accumulate adds on top
                matmul(m, n, k, &a, ta, &b, tb, &mut c, true);
                let twice: Vec<f32> = want.iter().map(|v| 2.0 * v).collect();
                assert_close(&format!("{ta:?}{tb:?} acc"), &c, &twice, 1e-5);
            }
        }
    }
}
