//! The standard way of reporting a 2D/3D registration (the Utrecht gold-standard protocol, van
//! de Kraats et al. 2005): starts at initial mTREs spread evenly over a range, success by a
//! final-mTRE threshold, success rates per 1 mm bin of initial mTRE, the capture range, and
//! paired differences between methods with a bootstrap confidence interval.

use glam::DVec3;

use crate::geometry::space::SplitMix;
use crate::geometry::Pose;

/// `n` starts about `truth` whose initial mTRE (over `points`) is spread evenly over
/// `(0, max_mtre_mm]`: start `i` has mTRE `max * (i + 0.5) / n` (to 1e-6 mm), in a random
/// direction of the six parameters (rotations and translations mixed in a random proportion).
pub fn starts_by_mtre(
    truth: &Pose,
    points: &[DVec3],
    max_mtre_mm: f64,
    n: usize,
    rng: &mut SplitMix,
) -> Vec<Pose> {
    (0..n)
        .map(|i| {
            let want = max_mtre_mm * (i as f64 + 0.5) / n as f64;
            let dir = direction6(rng);
            start_at(truth, points, &dir, want)
        })
        .collect()
}

/// A random unit direction of the six parameters, degrees and mm: a random split between the
/// rotation and the translation, each in a uniformly random direction.
fn direction6(rng: &mut SplitMix) -> [f64; 6] {
    let unit3 = |rng: &mut SplitMix| loop {
        let v: [f64; 3] = std::array::from_fn(|_| rng.range(-1.0, 1.0));
        let n = (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt();
        if n > 1e-3 && n <= 1.0 {
            break v.map(|x| x / n);
        }
    };
    let share = rng.next_f64();
    let (r, t) = (unit3(rng), unit3(rng));
    let (a, b) = (share.sqrt(), (1.0 - share).sqrt());
    [r[0] * a, r[1] * a, r[2] * a, t[0] * b, t[1] * b, t[2] * b]
}

/// `truth` moved by `s * dir` (degrees and mm) with `s` such that the mTRE is `want`.
fn start_at(truth: &Pose, points: &[DVec3], dir: &[f64; 6], want: f64) -> Pose {
    let t = truth.to_array();
    let at = |s: f64| Pose::from_array(std::array::from_fn(|k| t[k] + s * dir[k]));
    let mtre = |s: f64| at(s).mtre_mm(truth, points);
    // Grow the bracket until it passes `want`, then bisect (mTRE grows with s near the truth).
    let mut hi = 1.0;
    while mtre(hi) < want && hi < 1e4 {
        hi *= 2.0;
    }
    let mut lo = 0.0;
    for _ in 0..80 {
        let mid = 0.5 * (lo + hi);
        if mtre(mid) < want {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    at(0.5 * (lo + hi))
}

/// One registration as the protocol reports it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Trial {
    pub initial_mtre_mm: f64,
    pub final_mtre_mm: f64,
}

/// Per bin `[k, k + 1) * bin_mm` of initial mTRE (from 0 to the largest): the trials in it and
/// those whose final mTRE is below `success_mm`.
pub fn success_by_bin(trials: &[Trial], bin_mm: f64, success_mm: f64) -> Vec<(usize, usize)> {
    let top = trials.iter().map(|t| t.initial_mtre_mm).fold(0.0, f64::max);
    let bins = ((top / bin_mm).floor() as usize + 1).max(1);
    let mut out = vec![(0, 0); bins];
    for t in trials {
        let k = ((t.initial_mtre_mm / bin_mm).floor() as usize).min(bins - 1);
        out[k].0 += 1;
        out[k].1 += usize::from(t.final_mtre_mm < success_mm);
    }
    out
}

/// The capture range: the largest initial mTRE (a bin edge, mm) up to which every bin's
/// success rate is at least `rate` (0.95 in the protocol); 0 when the first bin falls short.
/// Empty bins neither pass nor end the range.
pub fn capture_range(trials: &[Trial], bin_mm: f64, success_mm: f64, rate: f64) -> f64 {
    let mut edge = 0.0;
    for (k, (n, ok)) in success_by_bin(trials, bin_mm, success_mm)
        .iter()
        .enumerate()
    {
        if *n == 0 {
            continue;
        }
        if (*ok as f64) < rate * *n as f64 {
            break;
        }
        edge = (k + 1) as f64 * bin_mm;
    }
    edge
}

/// The median of `v` (NaN when empty).
pub fn median(v: &[f64]) -> f64 {
    let mut s: Vec<f64> = v.to_vec();
    s.sort_by(f64::total_cmp);
    match s.len() {
        0 => f64::NAN,
        n if n % 2 == 1 => s[n / 2],
        n => 0.5 * (s[n / 2 - 1] + s[n / 2]),
    }
}

/// A percentile bootstrap confidence interval (`level`, e.g. 0.95) of the median of paired
/// differences `d` (method A's final mTRE less method B's on the same target and start), from
/// `resamples` resamples drawn from `rng`: `(median, lo, hi)`.
pub fn bootstrap_median(
    d: &[f64],
    resamples: usize,
    level: f64,
    rng: &mut SplitMix,
) -> (f64, f64, f64) {
    if d.is_empty() {
        return (f64::NAN, f64::NAN, f64::NAN);
    }
    let n = d.len();
    let mut medians: Vec<f64> = (0..resamples)
        .map(|_| {
            let s: Vec<f64> = (0..n)
                .map(|_| d[((rng.next_f64() * n as f64) as usize).min(n - 1)])
                .collect();
            median(&s)
        })
        .collect();
    medians.sort_by(f64::total_cmp);
    let at = |q: f64| medians[((q * (resamples - 1) as f64).round() as usize).min(resamples - 1)];
    let tail = 0.5 * (1.0 - level);
    (median(d), at(tail), at(1.0 - tail))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::register::mtre_points;

    #[test]
    fn starts_spread_evenly_over_the_range() {
        let truth = Pose::new([1.0, -2.0, 0.5], [3.0, 1.0, -4.0]);
        let points = mtre_points(100.0);
        let starts = starts_by_mtre(&truth, &points, 20.0, 40, &mut SplitMix(3));
        for (i, s) in starts.iter().enumerate() {
            let want = 20.0 * (i as f64 + 0.5) / 40.0;
            let got = s.mtre_mm(&truth, &points);
            assert!((got - want).abs() < 1e-6, "start {i}: {got} vs {want}");
        }
        // Rotations and translations mixed: some starts mostly one, some mostly the other.
        let rot = |p: &Pose| p.rotation_error_deg(&truth);
        assert!(starts.iter().any(|p| rot(p) > 3.0) && starts.iter().any(|p| rot(p) < 0.5));
    }

    #[test]
    fn success_rates_and_the_capture_range() {
        let trial = |i: f64, f: f64| Trial {
            initial_mtre_mm: i,
            final_mtre_mm: f,
        };
        // Bins 0-1, 1-2: all succeed; 2-3: 19 of 20 (95%); 3-4: 1 of 2.
        let mut trials = vec![trial(0.5, 0.2), trial(1.5, 0.3)];
        trials.extend((0..20).map(|k| trial(2.5, if k == 0 { 3.0 } else { 0.4 })));
        trials.extend([trial(3.5, 0.5), trial(3.7, 5.0)]);
        let bins = success_by_bin(&trials, 1.0, 1.0);
        assert_eq!(bins, vec![(1, 1), (1, 1), (20, 19), (2, 1)]);
        assert_eq!(capture_range(&trials, 1.0, 1.0, 0.95), 3.0);
        assert_eq!(capture_range(&[trial(0.5, 2.0)], 1.0, 1.0, 0.95), 0.0);
        // An empty bin between passing ones does not end the range.
        let gap = [trial(0.5, 0.1), trial(2.5, 0.1), trial(3.5, 4.0)];
        assert_eq!(capture_range(&gap, 1.0, 1.0, 0.95), 3.0);
    }

    #[test]
    fn the_bootstrap_brackets_the_median() {
        let mut rng = SplitMix(11);
        // Differences centred on 0.05 with spread 0.1: the interval holds 0.05 and is narrow.
        let d: Vec<f64> = (0..200)
            .map(|_| 0.05 + 0.1 * (rng.next_f64() - 0.5) * 2.0)
            .collect();
        let (m, lo, hi) = bootstrap_median(&d, 2000, 0.95, &mut SplitMix(5));
        assert!(
            lo <= m && m <= hi && lo < 0.05 && 0.05 < hi,
            "{lo} {m} {hi}"
        );
        assert!(hi - lo < 0.05, "width {}", hi - lo);
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, 2.0, 3.0]), 2.5);
        assert!(bootstrap_median(&[], 10, 0.95, &mut rng).0.is_nan());
    }
}
