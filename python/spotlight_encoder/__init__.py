"""Plain-PyTorch loader for Spotlight slot-encoder exports (depends on torch + safetensors only).

    import spotlight_encoder
    model = spotlight_encoder.load("exports/dinosaur_rob")      # strict key matching
    slots, masks = model.encode(frames_uint8, num_slots=8)       # (B,T,K,D), (B,T,K,h,w)

`spotlight_encoder.model` holds every module on its own (the Rust port's parity reference).
"""

from .config import FORMAT, FORMAT_VERSION, ExportError, ModelConfig
from .encoder import Encoded, SlotModel
from .export import load, read_config, save
from .model import OCL, VIDEOSAUR, Numerics

__all__ = [
    "load", "save", "read_config", "FORMAT", "FORMAT_VERSION", "ExportError", "ModelConfig", "Encoded", "SlotModel", "Numerics", "OCL", "VIDEOSAUR",
]
