//! Object-discovery metrics on integer label maps (videosaur/metrics.py; model-spec §3.7):
//! ARI with the SAVi formula (1 when the denominator is 0), FG-ARI (GT background 0 ignored), and mBO
//! (for each GT object the best IoU over predicted segments, averaged over the objects present).
//! Image metrics take one frame; video metrics take the whole (t, h, w) volume, so slot identity
//! has to persist over time.
use std::collections::HashMap;

/// Contingency counts of (gt, pred) pairs over the pixels kept by `keep`.
fn contingency(gt: &[u8], pred: &[u16], keep: impl Fn(u8) -> bool) -> HashMap<(u8, u16), u64> {
    let mut n = HashMap::new();
    for (&g, &p) in gt.iter().zip(pred) {
        if keep(g) {
            *n.entry((g, p)).or_insert(0u64) += 1;
        }
    }
    n
}

/// Adjusted Rand index of two labelings of the same pixels. `ignore_background` drops GT label 0.
/// Returns None when no pixel is left to score (e.g. a frame with no foreground).
pub fn ari(gt: &[u8], pred: &[u16], ignore_background: bool) -> Option<f64> {
    let n = contingency(gt, pred, |g| !ignore_background || g != 0);
    let total: u64 = n.values().sum();
    if total == 0 {
        return None;
    }
    let (mut a, mut b) = (HashMap::<u8, u64>::new(), HashMap::<u16, u64>::new());
    let mut rindex = 0.0;
    for (&(g, p), &c) in &n {
        *a.entry(g).or_insert(0) += c;
        *b.entry(p).or_insert(0) += c;
        rindex += (c as f64) * (c as f64 - 1.0);
    }
    let pairs = |m: &mut dyn Iterator<Item = u64>| m.map(|c| c as f64 * (c as f64 - 1.0)).sum::<f64>();
    let aindex = pairs(&mut a.values().copied());
    let bindex = pairs(&mut b.values().copied());
    let t = total as f64;
    let expected = aindex * bindex / (t * (t - 1.0)).max(1.0);
    let max = (aindex + bindex) / 2.0;
    let denom = max - expected;
    // SAVi/videosaur: both labelings a single cluster (or all singletons) → ARI 1.
    Some(if denom == 0.0 { 1.0 } else { (rindex - expected) / denom })
}

/// Mean best overlap: for each GT object (label ≠ 0) present, max IoU over predicted labels.
pub fn mbo(gt: &[u8], pred: &[u16]) -> Option<f64> {
    let n = contingency(gt, pred, |_| true);
    let (mut gsize, mut psize) = (HashMap::<u8, u64>::new(), HashMap::<u16, u64>::new());
    for (&(g, p), &c) in &n {
        *gsize.entry(g).or_insert(0) += c;
        *psize.entry(p).or_insert(0) += c;
    }
    let mut best = HashMap::<u8, f64>::new();
    for (&(g, p), &inter) in &n {
        if g == 0 {
            continue;
        }
        let union = gsize[&g] + psize[&p] - inter;
        let iou = inter as f64 / union as f64;
        let e = best.entry(g).or_insert(0.0);
        if iou > *e {
            *e = iou;
        }
    }
    if best.is_empty() { None } else { Some(best.values().sum::<f64>() / best.len() as f64) }
}

/// Running means of the three metrics the paper reports.
#[derive(Debug, Default, Clone, serde::Serialize)]
pub struct SlotMetrics {
    /// Per-frame FG-ARI, mean over frames with foreground.
    pub fg_ari: f64,
    /// Per-frame mBO, mean over frames with objects.
    pub mbo: f64,
    /// FG-ARI over each clip's (t, h, w) volume, mean over clips.
    pub video_fg_ari: f64,
    /// Clips scored.
    pub clips: usize,
    #[serde(skip)]
    sums: [f64; 3],
    #[serde(skip)]
    counts: [usize; 3],
}

impl SlotMetrics {
    /// Adds one clip: `gt` and `pred` are (T, H·W) label maps flattened frame after frame.
    pub fn add_clip(&mut self, gt: &[u8], pred: &[u16], t: usize) {
        let plane = gt.len() / t.max(1);
        for ti in 0..t {
            let (g, p) = (&gt[ti * plane..(ti + 1) * plane], &pred[ti * plane..(ti + 1) * plane]);
            if let Some(v) = ari(g, p, true) {
                self.sums[0] += v;
                self.counts[0] += 1;
            }
            if let Some(v) = mbo(g, p) {
                self.sums[1] += v;
                self.counts[1] += 1;
            }
        }
        if let Some(v) = ari(gt, pred, true) {
            self.sums[2] += v;
            self.counts[2] += 1;
        }
        self.clips += 1;
        let mean = |i: usize| if self.counts[i] == 0 { 0.0 } else { self.sums[i] / self.counts[i] as f64 };
        (self.fg_ari, self.mbo, self.video_fg_ari) = (mean(0), mean(1), mean(2));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ari_matches_sklearn_values() {
        // sklearn.metrics.adjusted_rand_score([0,0,1,1,2,2], [0,0,1,2,2,2]) = 0.4444444444444444
        let gt = [1u8, 1, 2, 2, 3, 3];
        let pred = [0u16, 0, 1, 2, 2, 2];
        assert!((ari(&gt, &pred, false).unwrap() - 0.444_444_444_444_444_4).abs() < 1e-12);
        // Permuted labels score 1; background pixels are ignored for FG-ARI.
        assert_eq!(ari(&[1, 1, 2, 2], &[7, 7, 3, 3], false), Some(1.0));
        assert_eq!(ari(&[0, 0, 1, 1, 2, 2], &[5, 6, 1, 1, 2, 2], true), Some(1.0));
        // A single predicted cluster over two GT objects: ARI 0.
        assert_eq!(ari(&[1, 1, 2, 2], &[0, 0, 0, 0], false), Some(0.0));
        assert_eq!(ari(&[0, 0], &[0, 1], true), None);
    }

    #[test]
    fn mbo_is_best_iou_per_object() {
        // object 1 = px 0..4, object 2 = px 4..6; pred 0 covers px 0..3, pred 1 covers px 3..6.
        let gt = [1u8, 1, 1, 1, 2, 2];
        let pred = [0u16, 0, 0, 1, 1, 1];
        // IoU(1, pred0) = 3/4; IoU(2, pred1) = 2/3.
        assert!((mbo(&gt, &pred).unwrap() - (0.75 + 2.0 / 3.0) / 2.0).abs() < 1e-12);
    }
}
