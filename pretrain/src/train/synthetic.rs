//! Procedural clips with ground-truth instance masks: flat-coloured rectangles and discs moving on a
//! flat background. A deterministic function of (seed, split, clip index), so the stream position is
//! one integer (exact resume) and held-out clips never overlap training ones. Used by unit tests and
//! as a data source that needs no files; real runs read shards through the clip loader.
use super::data::{ClipSource, Clips};
use crate::error::{Error, Result};
use super::rng::Pcg;
use rand::{Rng, SeedableRng};
use serde::{Deserialize, Serialize};

/// `[data.synthetic]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SyntheticConfig {
    /// Frame height = width in pixels.
    pub resolution: usize,
    /// Frames per clip T.
    pub clip_len: usize,
    /// Clips per batch B.
    pub batch_size: usize,
    /// Minimum objects per clip.
    pub min_objects: usize,
    /// Maximum objects per clip.
    pub max_objects: usize,
    /// Seed of the clip stream.
    pub seed: u64,
    /// Maximum speed of an object in pixels per frame.
    pub max_speed: f64,
}

impl Default for SyntheticConfig {
    fn default() -> Self {
        Self { resolution: 64, clip_len: 3, batch_size: 16, min_objects: 2, max_objects: 3, seed: 0, max_speed: 2.0 }
    }
}

/// Training and held-out clips come from disjoint seed streams.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Split {
    Train,
    Holdout,
}

#[derive(Debug)]
pub struct SyntheticSource {
    cfg: SyntheticConfig,
    split: Split,
    next_clip: u64,
}

impl SyntheticSource {
    pub fn new(cfg: &SyntheticConfig, split: Split) -> Result<Self> {
        if cfg.resolution < 8 || cfg.clip_len == 0 || cfg.batch_size == 0 || cfg.min_objects == 0 || cfg.max_objects < cfg.min_objects || cfg.max_objects > 254 {
            return Err(Error::Data(format!("data.synthetic: invalid sizes {cfg:?}")));
        }
        Ok(Self { cfg: cfg.clone(), split, next_clip: 0 })
    }

    fn render(&self, clip: u64, frames: &mut [f32], masks: &mut [u8]) {
        let stream = match self.split {
            Split::Train => 0,
            Split::Holdout => 1u64 << 63,
        };
        let mut rng = Pcg::seed_from_u64(self.cfg.seed ^ stream ^ clip.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let (r, t) = (self.cfg.resolution, self.cfg.clip_len);
        let rf = r as f64;
        let colour = |rng: &mut Pcg| [rng.random::<f32>(), rng.random::<f32>(), rng.random::<f32>()];
        let bg = colour(&mut rng);
        let n = rng.random_range(self.cfg.min_objects..=self.cfg.max_objects);
        struct Obj { c: [f32; 3], x: f64, y: f64, vx: f64, vy: f64, hw: f64, hh: f64, disc: bool }
        let objs: Vec<Obj> = (0..n)
            .map(|_| {
                let v = self.cfg.max_speed;
                Obj {
                    c: colour(&mut rng),
                    x: rng.random_range(0.2..0.8) * rf,
                    y: rng.random_range(0.2..0.8) * rf,
                    vx: rng.random_range(-v..=v),
                    vy: rng.random_range(-v..=v),
                    hw: rng.random_range(0.1..0.22) * rf,
                    hh: rng.random_range(0.1..0.22) * rf,
                    disc: rng.random::<bool>(),
                }
            })
            .collect();
        let plane = r * r;
        for ti in 0..t {
            let (f, m) = (&mut frames[ti * 3 * plane..(ti + 1) * 3 * plane], &mut masks[ti * plane..(ti + 1) * plane]);
            for y in 0..r {
                for x in 0..r {
                    let (mut c, mut id) = (bg, 0u8);
                    for (i, o) in objs.iter().enumerate() {
                        let (cx, cy) = (o.x + o.vx * ti as f64, o.y + o.vy * ti as f64);
                        let (dx, dy) = ((x as f64 + 0.5 - cx) / o.hw, (y as f64 + 0.5 - cy) / o.hh);
                        let inside = if o.disc { dx * dx + dy * dy <= 1.0 } else { dx.abs() <= 1.0 && dy.abs() <= 1.0 };
                        if inside {
                            c = o.c; // later objects occlude earlier ones
                            id = (i + 1) as u8;
                        }
                    }
                    for ch in 0..3 {
                        f[ch * plane + y * r + x] = c[ch];
                    }
                    m[y * r + x] = id;
                }
            }
        }
    }
}

impl ClipSource for SyntheticSource {
    fn next_clips(&mut self) -> Result<Clips> {
        let (b, t, r) = (self.cfg.batch_size, self.cfg.clip_len, self.cfg.resolution);
        let mut frames = vec![0f32; b * t * 3 * r * r];
        let mut masks = vec![0u8; b * t * r * r];
        for i in 0..b {
            let clip = self.next_clip + i as u64;
            self.render(clip, &mut frames[i * t * 3 * r * r..(i + 1) * t * 3 * r * r], &mut masks[i * t * r * r..(i + 1) * t * r * r]);
        }
        self.next_clip += b as u64;
        Ok(Clips { b, t, h: r, w: r, frames, masks: Some(masks), refs: Vec::new() })
    }

    fn state(&self) -> serde_json::Value {
        serde_json::json!({ "next_clip": self.next_clip })
    }

    fn restore(&mut self, state: &serde_json::Value) -> Result<()> {
        self.next_clip = state
            .get("next_clip")
            .and_then(|v| v.as_u64())
            .ok_or_else(|| Error::Data(format!("synthetic source state {state} has no `next_clip`")))?;
        Ok(())
    }
}
