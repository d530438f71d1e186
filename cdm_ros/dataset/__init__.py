"""Dataset: segments, shards on disk, generation, validation."""
