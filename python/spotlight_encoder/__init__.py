"""Plain-PyTorch loader for Spotlight slot-encoder exports."""
