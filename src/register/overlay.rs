//! A checkerboard overlay of a DRR and an X-ray: the picture a physicist checks a registration
//! by (edges that continue across the squares).

/// Each image standardised (mean 0, unit deviation) and mapped to [0, 1] over +-2.5 standard
/// deviations.
pub fn standardised(px: &[f32]) -> Vec<f32> {
    let n = px.len() as f64;
    let mean = px.iter().map(|&v| v as f64).sum::<f64>() / n;
    let sd = (px.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / n)
        .sqrt()
        .max(1e-12);
    px.iter()
        .map(|&v| (((v as f64 - mean) / sd / 5.0 + 0.5).clamp(0.0, 1.0)) as f32)
        .collect()
}

/// A checkerboard of `drr` and `xray` (both `cols x rows`, row-major), each standardised, in
/// 8 squares across the longer side: the DRR on the squares whose row + column is even.
pub fn checkerboard(drr: &[f32], xray: &[f32], cols: usize, rows: usize) -> Vec<f32> {
    let (a, b) = (standardised(drr), standardised(xray));
    let sq = (cols.max(rows) / 8).max(1);
    (0..rows * cols)
        .map(|i| {
            let (r, c) = (i / cols, i % cols);
            if (r / sq + c / sq) % 2 == 0 {
                a[i]
            } else {
                b[i]
            }
        })
        .collect()
}

/// Images placed side by side (top-aligned, black below the shorter ones).
pub fn side_by_side(tiles: &[super::xray::Image]) -> super::xray::Image {
    let rows = tiles.iter().map(|t| t.rows).max().unwrap_or(0) as usize;
    let cols: usize = tiles.iter().map(|t| t.cols as usize).sum();
    let mut out = vec![0.0f32; rows * cols];
    let mut x0 = 0;
    for t in tiles {
        let c = t.cols as usize;
        for row in 0..t.rows as usize {
            out[row * cols + x0..row * cols + x0 + c]
                .copy_from_slice(&t.pixels[row * c..(row + 1) * c]);
        }
        x0 += c;
    }
    super::xray::Image {
        cols: cols as u32,
        rows: rows as u32,
        pixels: out,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tiles_sit_side_by_side_top_aligned() {
        use crate::register::xray::Image;
        let a = Image {
            cols: 2,
            rows: 2,
            pixels: vec![1.0, 2.0, 3.0, 4.0],
        };
        let b = Image {
            cols: 1,
            rows: 1,
            pixels: vec![9.0],
        };
        let t = side_by_side(&[a, b]);
        assert_eq!((t.cols, t.rows), (3, 2));
        assert_eq!(t.pixels, vec![1.0, 2.0, 9.0, 3.0, 4.0, 0.0]);
    }

    #[test]
    fn squares_alternate_between_the_two_images() {
        let (cols, rows) = (16, 8);
        let drr: Vec<f32> = (0..cols * rows).map(|i| (i % 7) as f32).collect();
        let xray: Vec<f32> = (0..cols * rows).map(|i| (i % 5) as f32 * 3.0).collect();
        let o = checkerboard(&drr, &xray, cols, rows);
        let (a, b) = (standardised(&drr), standardised(&xray));
        // 2-pixel squares: (0, 0) from the DRR, (0, 2) and (2, 0) from the X-ray, (2, 2) DRR.
        assert_eq!(o[0], a[0]);
        assert_eq!(o[2], b[2]);
        assert_eq!(o[2 * cols], b[2 * cols]);
        assert_eq!(o[2 * cols + 2], a[2 * cols + 2]);
        assert!(o.iter().all(|v| (0.0..=1.0).contains(v)));
    }
}
