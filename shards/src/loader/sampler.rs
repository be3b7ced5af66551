//! The clip stream: which dataset, episode, start frame, camera, crop and flip each clip gets.
//!
//! Runs on one thread and is a pure function of (config, index, state): clip `c` draws everything from its own
//! RNG seeded by (seed, rank, c), and the only other state is each dataset's episode stream cursor and shuffle
//! buffer. So the stream never depends on thread count, and [`LoaderState`] (a few integers and buffer ids)
//! restores it exactly.

use std::collections::BTreeMap;

use rand::{Rng, SeedableRng};
use rand_pcg::Pcg64Mcg;

use super::index::{DatasetIndex, hash_str, mix_keys};

/// Where the stream of one rank stands; serialize it with serde (JSON) into checkpoints.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoaderState {
    /// State layout version (1).
    pub version: u32,
    /// Hash of the stream-defining config and the episode index: a restore against other data or another
    /// config is refused instead of silently continuing a different stream.
    pub fingerprint: String,
    /// Clips delivered so far = the `clip_id` of the next clip.
    pub clips: u64,
    /// Per dataset: the episode stream position and the shuffle buffer.
    pub datasets: BTreeMap<String, StreamState>,
}

/// One dataset's episode stream: epoch `e` visits the shards in an order shuffled by (seed, dataset, e), the
/// episodes of a shard in file order.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct StreamState {
    pub epoch: u64,
    /// Position of the next episode within the epoch.
    pub next: usize,
    /// Buffered episode ids (positions in this rank's episode list of the dataset).
    pub buffer: Vec<u32>,
}

/// One clip to decode: every random choice already made.
#[derive(Debug, Clone, PartialEq)]
pub struct ClipSpec {
    pub clip_id: u64,
    /// Index into the loader's datasets.
    pub dataset: usize,
    /// Index into that dataset's `episodes`.
    pub episode: u32,
    /// Index into that dataset's `cameras`.
    pub camera: usize,
    /// First frame of the clip within the episode.
    pub start: usize,
    /// Crop offset as fractions of the free range along x and y (each in [0, 1)); 0.5 for centre crops.
    pub crop_frac: (f64, f64),
    pub flip: bool,
}

/// The draw rules that come from the config.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DrawRules {
    pub seed: u64,
    pub rank: usize,
    pub clip_len: usize,
    pub shuffle_buffer: usize,
    pub drop_first: usize,
    pub drop_last: usize,
    pub random_crop: bool,
    pub hflip_prob: f64,
}

pub struct Sampler {
    rules: DrawRules,
    /// Cumulative dataset probabilities (last = 1).
    cdf: Vec<f64>,
    /// Per dataset: (epoch, its episode order) of the epoch last used.
    order_cache: Vec<Option<(u64, Vec<u32>)>>,
}

impl Sampler {
    /// `probs` must have one positive entry per dataset with episodes; they are normalised here.
    pub fn new(rules: DrawRules, probs: &[f64]) -> Self {
        let total: f64 = probs.iter().sum();
        let mut acc = 0.0;
        let mut cdf: Vec<f64> = probs.iter().map(|p| {
            acc += p / total;
            acc
        }).collect();
        if let Some(last) = cdf.last_mut() {
            *last = 1.0;
        }
        Self { rules, cdf, order_cache: vec![None; probs.len()] }
    }

    /// The state before the first clip: every buffer filled from the start of epoch 0.
    pub fn initial_state(&mut self, datasets: &[DatasetIndex], fingerprint: String) -> LoaderState {
        let mut out = BTreeMap::new();
        for (d, ds) in datasets.iter().enumerate() {
            let mut stream = StreamState { epoch: 0, next: 0, buffer: Vec::new() };
            let size = self.rules.shuffle_buffer.min(ds.episodes.len());
            for _ in 0..size {
                let id = self.next_episode(d, ds, &mut stream);
                stream.buffer.push(id);
            }
            out.insert(ds.name.clone(), stream);
        }
        LoaderState { version: 1, fingerprint, clips: 0, datasets: out }
    }

    /// Draws the next clip and advances `state`. Datasets must match the state's (checked at restore).
    pub fn next_clip(&mut self, datasets: &[DatasetIndex], state: &mut LoaderState) -> ClipSpec {
        let r = self.rules;
        let clip_id = state.clips;
        state.clips += 1;
        let mut rng = Pcg64Mcg::seed_from_u64(mix_keys(&[r.seed, r.rank as u64, clip_id]));
        // Always the same number of draws in the same order, whatever the config enables.
        let u_dataset: f64 = rng.random();
        let u_slot: f64 = rng.random();
        let u_camera: f64 = rng.random();
        let u_start: f64 = rng.random();
        let crop: (f64, f64) = (rng.random(), rng.random());
        let u_flip: f64 = rng.random();

        let dataset = self.cdf.iter().position(|&c| u_dataset < c).unwrap_or(self.cdf.len() - 1);
        let ds = &datasets[dataset];
        let mut stream = state.datasets.remove(&ds.name).unwrap_or(StreamState { epoch: 0, next: 0, buffer: vec![] });
        let slot = pick(u_slot, stream.buffer.len());
        let episode = stream.buffer[slot];
        stream.buffer[slot] = self.next_episode(dataset, ds, &mut stream);
        state.datasets.insert(ds.name.clone(), stream);

        let ep = ds.episodes[episode as usize];
        let first = r.drop_first;
        let last = ep.len - r.drop_last - ds.span(r.clip_len); // eligibility guarantees ≥ first
        let start = first + pick(u_start, last - first + 1);
        ClipSpec {
            clip_id,
            dataset,
            episode,
            camera: pick(u_camera, ds.cameras.len().max(1)),
            start,
            crop_frac: if r.random_crop { crop } else { (0.5, 0.5) },
            flip: u_flip < r.hflip_prob,
        }
    }

    /// Next episode id of dataset `d`'s stream, rolling into the next epoch at the end.
    fn next_episode(&mut self, d: usize, ds: &DatasetIndex, stream: &mut StreamState) -> u32 {
        if stream.next >= ds.episodes.len() {
            stream.epoch += 1;
            stream.next = 0;
        }
        let order = match &self.order_cache[d] {
            Some((epoch, order)) if *epoch == stream.epoch => order,
            _ => {
                let order = epoch_order(self.rules.seed, ds, stream.epoch);
                &self.order_cache[d].insert((stream.epoch, order)).1
            }
        };
        let id = order[stream.next];
        stream.next += 1;
        id
    }
}

/// Episode order of one epoch: shards in a seeded random order, episodes within a shard in file order (so
/// consecutive reads stay in one file; the shuffle buffer mixes across shards).
fn epoch_order(seed: u64, ds: &DatasetIndex, epoch: u64) -> Vec<u32> {
    let mut shards: Vec<usize> = (0..ds.by_shard.len()).collect();
    let mut rng = Pcg64Mcg::seed_from_u64(mix_keys(&[seed, hash_str(&ds.name), epoch, 0xE90C]));
    // Fisher-Yates with our own draws (rand's `shuffle` algorithm may change between releases).
    for i in (1..shards.len()).rev() {
        let j = pick(rng.random(), i + 1);
        shards.swap(i, j);
    }
    shards.iter().flat_map(|&s| ds.by_shard[s].iter().copied()).collect()
}

/// Maps u ∈ [0, 1) to 0..n (n ≥ 1).
fn pick(u: f64, n: usize) -> usize {
    ((u * n as f64) as usize).min(n.saturating_sub(1))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::loader::config::LoaderConfig;
    use crate::loader::index::{plan_dataset, tests::source};

    fn rules(seed: u64, buffer: usize) -> DrawRules {
        DrawRules {
            seed, rank: 0, clip_len: 4, shuffle_buffer: buffer, drop_first: 0, drop_last: 0,
            random_crop: true, hflip_prob: 0.5,
        }
    }

    fn datasets() -> Vec<DatasetIndex> {
        let cfg = LoaderConfig::default();
        vec![
            plan_dataset(&source("a", 5.0, 3, &[6, 9, 12]), vec!["image_0".into(), "image_1".into()], &cfg),
            plan_dataset(&source("b", 5.0, 1, &[20; 5]), vec!["image_0".into()], &cfg),
        ]
    }

    fn draw(seed: u64, buffer: usize, probs: &[f64], n: usize) -> Vec<ClipSpec> {
        let ds = datasets();
        let mut s = Sampler::new(rules(seed, buffer), probs);
        let mut st = s.initial_state(&ds, String::new());
        (0..n).map(|_| s.next_clip(&ds, &mut st)).collect()
    }

    #[test]
    fn clips_fit_their_episode() {
        let ds = datasets();
        for c in draw(7, 4, &[1.0, 1.0], 2000) {
            let ep = ds[c.dataset].episodes[c.episode as usize];
            assert!(c.start + 4 <= ep.len, "{c:?} in {ep:?}");
            assert!(c.camera < ds[c.dataset].cameras.len());
            assert!((0.0..1.0).contains(&c.crop_frac.0));
        }
    }

    #[test]
    fn same_seed_same_stream_other_seed_other_stream() {
        assert_eq!(draw(3, 4, &[1.0, 2.0], 300), draw(3, 4, &[1.0, 2.0], 300));
        assert_ne!(draw(3, 4, &[1.0, 2.0], 300), draw(4, 4, &[1.0, 2.0], 300));
    }

    #[test]
    fn dataset_frequencies_match_probabilities() {
        // 20 000 draws with p(b) = 0.75: sd = sqrt(p(1-p)/n) = 0.0031, the bound 0.015 is ~5 sd.
        let clips = draw(11, 4, &[1.0, 3.0], 20_000);
        let fb = clips.iter().filter(|c| c.dataset == 1).count() as f64 / clips.len() as f64;
        assert!((fb - 0.75).abs() < 0.015, "p(b) = {fb}");
        let flips = clips.iter().filter(|c| c.flip).count() as f64 / clips.len() as f64;
        assert!((flips - 0.5).abs() < 0.02, "p(flip) = {flips}");
    }

    #[test]
    fn buffer_of_one_visits_every_episode_once_per_epoch() {
        let ds = datasets();
        let clips = draw(5, 1, &[1.0, 0.0], 18);
        let mut seen: Vec<u32> = clips[..9].iter().map(|c| c.episode).collect();
        seen.sort();
        assert_eq!(seen, (0..9).collect::<Vec<_>>());
        // Episodes of a shard stay together in stream order.
        let shard_of = |c: &ClipSpec| ds[0].episodes[c.episode as usize].shard;
        assert!(clips[..9].chunks(3).all(|w| w.iter().all(|c| shard_of(c) == shard_of(&w[0]))));
        // The next epoch shuffles the shard order again (seeded) and revisits everything.
        let mut again: Vec<u32> = clips[9..].iter().map(|c| c.episode).collect();
        again.sort();
        assert_eq!(again, seen);
    }

    #[test]
    fn continuing_from_a_cloned_state_equals_the_uninterrupted_stream() {
        let ds = datasets();
        let mut s = Sampler::new(rules(9, 3), &[1.0, 1.0]);
        let mut st = s.initial_state(&ds, String::new());
        let whole: Vec<_> = (0..100).map(|_| s.next_clip(&ds, &mut st)).collect();
        let mut s = Sampler::new(rules(9, 3), &[1.0, 1.0]);
        let mut st = s.initial_state(&ds, String::new());
        let head: Vec<_> = (0..37).map(|_| s.next_clip(&ds, &mut st)).collect();
        let json = serde_json::to_string(&st).unwrap();
        let mut st2: LoaderState = serde_json::from_str(&json).unwrap();
        let mut fresh = Sampler::new(rules(9, 3), &[1.0, 1.0]);
        let tail: Vec<_> = (0..63).map(|_| fresh.next_clip(&ds, &mut st2)).collect();
        assert_eq!([head, tail].concat(), whole);
    }
}
