"""Training of one chunk's 4D Gaussians: config presets, density control, losses, trainer."""

from splatlabel.train.config import DEFAULT, PRESETS, TINY, TrainConfig, get_preset
from splatlabel.train.data import ChunkData, load_chunk_data
from splatlabel.train.strategy import MCMCStrategy
from splatlabel.train.strategy_base import Strategy
from splatlabel.train.trainer import train_chunk

__all__ = ["DEFAULT", "PRESETS", "TINY", "ChunkData", "MCMCStrategy", "Strategy", "TrainConfig",
           "get_preset", "load_chunk_data", "train_chunk"]
