//! The episode index: which episodes of which shards a loader may draw clips from, built from manifest counts
//! alone (no file is opened). Applies, in order: the holdout split, clip eligibility (long enough for one clip
//! after the step drops) and the rank partition.

use super::config::{LoaderConfig, Subset};

/// One drawable episode: where its rows are and how long it is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeSlot {
    /// Index into [`DatasetIndex::shards`].
    pub shard: usize,
    /// First row of the episode in its shard.
    pub row_start: usize,
    /// Frames (rows) of the episode.
    pub len: usize,
    pub episode_index: u64,
}

/// One shard as the index sees it: its location and its episodes in file order.
#[derive(Debug, Clone, PartialEq)]
pub struct ShardEpisodes {
    /// URL or path of the Parquet file (as the reader opens it).
    pub url: String,
    /// `episode_index` of each episode in file order (manifest `ShardEntry::episode_index`).
    pub episode_indices: Vec<u64>,
    /// Frames per episode in file order (manifest `episode_frames`).
    pub episode_frames: Vec<usize>,
}

/// The facts about one dataset that the loader needs from its manifest.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetSource {
    pub name: String,
    pub fps: f32,
    pub cameras: Vec<String>,
    /// Cameras with a ground-truth mask column.
    pub masks: Vec<String>,
    pub state_dim: usize,
    /// Shards of the configured split, in manifest order.
    pub shards: Vec<ShardEpisodes>,
}

/// A dataset after planning: stride, cameras, and this rank's drawable episodes.
#[derive(Debug, Clone, PartialEq)]
pub struct DatasetIndex {
    pub name: String,
    pub native_fps: f32,
    /// Frame stride that reaches the target fps (1 = native).
    pub stride: usize,
    /// Cameras a clip may come from (one drawn uniformly per clip).
    pub cameras: Vec<String>,
    pub state_dim: usize,
    pub shard_urls: Vec<String>,
    /// This rank's eligible episodes, in stream order (shard by shard, file order).
    pub episodes: Vec<EpisodeSlot>,
    /// Ids into `episodes`, grouped by shard (the unit the epoch order shuffles).
    pub by_shard: Vec<Vec<u32>>,
    /// Frames in `shards` of the split before any filtering (Octo-style "transitions").
    pub total_frames: u64,
    /// Episodes dropped for being shorter than one clip.
    pub too_short: usize,
}

impl DatasetIndex {
    /// Frames a clip spans in the source episode: `(T - 1) · stride + 1`.
    pub fn span(&self, clip_len: usize) -> usize {
        (clip_len - 1) * self.stride + 1
    }
}

/// 64-bit mixing (SplitMix64 finalizer): turns structured keys into well-spread bits.
pub fn mix64(mut z: u64) -> u64 {
    z = z.wrapping_add(0x9E37_79B9_7F4A_7C15);
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

/// FNV-1a of a string: a stable (across platforms and Rust versions) hash of dataset names.
pub fn hash_str(s: &str) -> u64 {
    s.bytes().fold(0xcbf2_9ce4_8422_2325, |h, b| (h ^ u64::from(b)).wrapping_mul(0x0000_0100_0000_01B3))
}

/// Mixes a sequence of keys into one seed.
pub fn mix_keys(keys: &[u64]) -> u64 {
    keys.iter().fold(0x5EED_u64, |h, &k| mix64(h ^ mix64(k)))
}

/// Whether an episode is held out: a hash of (dataset, episode_index, salt) mapped to [0, 1) below `fraction`.
/// Independent of seed, rank and thread count, so a train loader and an eval loader agree.
pub fn is_held_out(dataset: &str, episode_index: u64, salt: u64, fraction: f64) -> bool {
    let h = mix_keys(&[hash_str(dataset), episode_index, salt]);
    ((h >> 11) as f64 / (1u64 << 53) as f64) < fraction
}

/// Integer stride to get from `native` to `target` fps, and a note when the target cannot be reached.
pub fn stride_for(native: f32, target: Option<f32>) -> (usize, Option<String>) {
    match target {
        None => (1, None),
        Some(t) if native < t => {
            (1, Some(format!("native {native} Hz is below the target {t} Hz: used at its native rate")))
        }
        Some(t) => {
            let stride = (native / t).round().max(1.0) as usize;
            let got = native / stride as f32;
            let note = ((got - t).abs() > 1e-3).then(|| format!("stride {stride} gives {got} Hz, not {t} Hz"));
            (stride, note)
        }
    }
}

/// Builds this rank's index of one dataset. Cameras must already be resolved.
pub fn plan_dataset(src: &DatasetSource, cameras: Vec<String>, cfg: &LoaderConfig) -> DatasetIndex {
    let (stride, _) = stride_for(src.fps, cfg.fps);
    let span = (cfg.clip_len - 1) * stride + 1;
    let need = span + cfg.drop_first_steps + cfg.drop_last_steps;
    let mut episodes = Vec::new();
    let mut by_shard = vec![Vec::new(); src.shards.len()];
    let (mut total_frames, mut too_short, mut eligible_pos) = (0u64, 0usize, 0usize);
    for (shard, entry) in src.shards.iter().enumerate() {
        let mut row_start = 0usize;
        for (&episode_index, &len) in entry.episode_indices.iter().zip(&entry.episode_frames) {
            let row = row_start;
            row_start += len;
            total_frames += len as u64;
            let held = is_held_out(&src.name, episode_index, cfg.holdout_salt, cfg.holdout_fraction);
            let wanted = match cfg.subset {
                Subset::All => true,
                Subset::Train => !held,
                Subset::Holdout => held,
            };
            if !wanted {
                continue;
            }
            if len < need {
                too_short += 1;
                continue;
            }
            // Rank partition over eligible episodes in global order: disjoint, covering, balanced to ±1.
            let mine = eligible_pos % cfg.world_size == cfg.rank;
            eligible_pos += 1;
            if mine {
                by_shard[shard].push(episodes.len() as u32);
                episodes.push(EpisodeSlot { shard, row_start: row, len, episode_index });
            }
        }
    }
    DatasetIndex {
        name: src.name.clone(),
        native_fps: src.fps,
        stride,
        cameras,
        state_dim: src.state_dim,
        shard_urls: src.shards.iter().map(|s| s.url.clone()).collect(),
        episodes,
        by_shard,
        total_frames,
        too_short,
    }
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;

    /// A dataset of `shards` shards with the given episode lengths each.
    pub fn source(name: &str, fps: f32, shards: usize, lens: &[usize]) -> DatasetSource {
        DatasetSource {
            name: name.into(),
            fps,
            cameras: vec!["image_0".into(), "image_1".into()],
            masks: vec!["image_0".into()],
            state_dim: 7,
            shards: (0..shards)
                .map(|s| ShardEpisodes {
                    url: format!("mem://{name}/{s}"),
                    episode_indices: (0..lens.len()).map(|k| (s * lens.len() + k) as u64).collect(),
                    episode_frames: lens.to_vec(),
                })
                .collect(),
        }
    }

    #[test]
    fn stride_rounds_and_reports_unreachable_rates() {
        assert_eq!(stride_for(15.0, Some(5.0)), (3, None));
        assert_eq!(stride_for(5.0, Some(5.0)), (1, None));
        assert_eq!(stride_for(15.0, None), (1, None));
        let (s, note) = stride_for(3.0, Some(5.0));
        assert_eq!(s, 1);
        assert!(note.unwrap().contains("native 3 Hz"));
        let (s, note) = stride_for(15.0, Some(4.0));
        assert_eq!(s, 4);
        assert!(note.unwrap().contains("3.75"));
    }

    #[test]
    fn rows_follow_episode_frames_and_short_episodes_are_dropped() {
        let src = source("d", 15.0, 2, &[10, 3, 12]);
        let cfg = LoaderConfig { clip_len: 4, fps: Some(5.0), ..Default::default() };
        // stride 3 → span 10: the 3-frame episode is too short in both shards.
        let idx = plan_dataset(&src, vec!["image_0".into()], &cfg);
        assert_eq!(idx.stride, 3);
        assert_eq!(idx.too_short, 2);
        assert_eq!(idx.total_frames, 50);
        let rows: Vec<_> = idx.episodes.iter().map(|e| (e.shard, e.row_start, e.len, e.episode_index)).collect();
        assert_eq!(rows, vec![(0, 0, 10, 0), (0, 13, 12, 2), (1, 0, 10, 3), (1, 13, 12, 5)]);
        assert_eq!(idx.by_shard, vec![vec![0, 1], vec![2, 3]]);
    }

    #[test]
    fn rank_partition_is_disjoint_covering_and_balanced() {
        let src = source("d", 5.0, 3, &[8; 7]);
        let all: Vec<u64> = plan_dataset(&src, vec![], &LoaderConfig::default())
            .episodes.iter().map(|e| e.episode_index).collect();
        assert_eq!(all.len(), 21);
        let mut union = Vec::new();
        for rank in 0..4 {
            let cfg = LoaderConfig { rank, world_size: 4, ..Default::default() };
            let mine: Vec<u64> = plan_dataset(&src, vec![], &cfg).episodes.iter().map(|e| e.episode_index).collect();
            assert!(mine.len() == 5 || mine.len() == 6, "rank {rank}: {}", mine.len());
            union.extend(mine);
        }
        union.sort();
        assert_eq!(union, all, "ranks must cover every episode exactly once");
    }

    #[test]
    fn holdout_split_is_disjoint_covering_and_near_the_fraction() {
        let src = source("bridge_dataset", 5.0, 4, &[8; 500]);
        let plan = |subset| {
            let cfg = LoaderConfig { holdout_fraction: 0.1, subset, ..Default::default() };
            plan_dataset(&src, vec![], &cfg).episodes.iter().map(|e| e.episode_index).collect::<Vec<_>>()
        };
        let (train, held, all) = (plan(Subset::Train), plan(Subset::Holdout), plan(Subset::All));
        assert_eq!(train.len() + held.len(), all.len());
        assert!(held.iter().all(|e| !train.contains(e)));
        // 2000 Bernoulli(0.1) draws: sd = 13.4, so ±60 is > 4 sd.
        assert!((held.len() as i64 - 200).abs() < 60, "held out {}", held.len());
        // The split does not depend on the seed or the rank (only on dataset, episode, salt).
        let cfg = LoaderConfig { holdout_fraction: 0.1, subset: Subset::Holdout, seed: 99, ..Default::default() };
        let held_seed: Vec<u64> = plan_dataset(&src, vec![], &cfg).episodes.iter().map(|e| e.episode_index).collect();
        assert_eq!(held_seed, held);
    }
}
