//! Frozen-feature cache: DINOv2 features of every frame of a shard root, computed once.
