//! DINOv2 ViT backbones (module tree = checkpoint keys).
