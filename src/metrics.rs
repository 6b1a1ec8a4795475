//! Image agreement measures used by tests and the bench: Pearson CC, relative L2, max abs.

/// How far `test` is from `reference`.
#[derive(Clone, Copy, Debug, Default, PartialEq, serde::Serialize)]
pub struct Agreement {
    /// Pearson correlation coefficient.
    pub cc: f64,
    /// `||test - ref||_2 / ||ref||_2`.
    pub rel_l2: f64,
    /// `max |test - ref|`, in the images' unit.
    pub max_abs: f64,
}

impl Agreement {
    /// Over several comparisons: the worst CC, the mean rel L2, the largest max |d|.
    pub fn summarize(ags: &[Agreement]) -> Agreement {
        Agreement {
            cc: ags.iter().map(|a| a.cc).fold(1.0, f64::min),
            rel_l2: ags.iter().map(|a| a.rel_l2).sum::<f64>() / ags.len().max(1) as f64,
            max_abs: ags.iter().map(|a| a.max_abs).fold(0.0, f64::max),
        }
    }
}

/// Compares two images of the same size (panics on a length mismatch: a caller bug).
pub fn compare(test: &[f32], reference: &[f32]) -> Agreement {
    assert_eq!(test.len(), reference.len(), "images of different sizes");
    let n = test.len() as f64;
    let (mut st, mut sr) = (0.0f64, 0.0f64);
    for (a, b) in test.iter().zip(reference) {
        st += *a as f64;
        sr += *b as f64;
    }
    let (mt, mr) = (st / n, sr / n);
    let (mut stt, mut srr, mut str_, mut d2, mut r2, mut mx) = (0.0f64, 0.0, 0.0, 0.0, 0.0, 0.0f64);
    for (a, b) in test.iter().zip(reference) {
        let (a, b) = (*a as f64, *b as f64);
        stt += (a - mt) * (a - mt);
        srr += (b - mr) * (b - mr);
        str_ += (a - mt) * (b - mr);
        d2 += (a - b) * (a - b);
        r2 += b * b;
        mx = mx.max((a - b).abs());
    }
    let cc = if stt > 0.0 && srr > 0.0 {
        (str_ / (stt * srr).sqrt()).clamp(-1.0, 1.0)
    } else if d2 == 0.0 {
        1.0
    } else {
        0.0
    };
    let rel_l2 = if r2 > 0.0 {
        (d2 / r2).sqrt()
    } else {
        d2.sqrt()
    };
    Agreement {
        cc,
        rel_l2,
        max_abs: mx,
    }
}

/// Median of a list (NaN-free input), 0 for an empty list.
pub fn median(values: &[f64]) -> f64 {
    if values.is_empty() {
        return 0.0;
    }
    let mut v = values.to_vec();
    v.sort_by(|a, b| a.total_cmp(b));
    let m = v.len() / 2;
    if v.len() % 2 == 1 {
        v[m]
    } else {
        0.5 * (v[m - 1] + v[m])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn identical_and_scaled() {
        let a = [1.0, 2.0, 3.0, 4.0];
        let s = compare(&a, &a);
        assert!(
            (s.cc - 1.0).abs() < 1e-15 && s.rel_l2 == 0.0 && s.max_abs == 0.0,
            "{s:?}"
        );
        let b = [2.0, 4.0, 6.0, 8.0];
        let s = compare(&b, &a);
        assert!((s.cc - 1.0).abs() < 1e-12);
        assert!((s.rel_l2 - 1.0).abs() < 1e-12);
        assert_eq!(s.max_abs, 4.0);
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
    }
}
