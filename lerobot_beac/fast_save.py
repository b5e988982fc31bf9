"""LeRobot's `save_episode` without its frame-by-frame pass over datasets that hold no images.

LeRobot 0.6 embeds image bytes into each episode's table before writing it
(`lerobot.datasets.io_utils.embed_images`) with ``datasets.Dataset.map(embed_table_storage,
batched=False)``: one Python call per frame, whether or not any column holds an image. A BEAC
dataset (state, action, mode label) has none, and for a robot-length episode that pass is nearly
all of the save (``python benchmarks/long_episode_save.py`` measures it: 1.2 s against 0.13 s for
3,000 frames on the project machine; about 8 s on a slower host), which a person recording
with beac-teleop waits after every episode.

`skip_embedding_without_images` makes LeRobot's episode writer skip the pass when no feature
needs embedding, by the test `embed_table_storage` itself applies to each column
(`datasets.features.features.require_storage_embed`), so the parquet written is the same
(tested). Datasets with images take LeRobot's own path, unchanged.
"""

from __future__ import annotations

import datasets
from datasets.features.features import require_storage_embed
from lerobot.datasets import dataset_writer


def skip_embedding_without_images() -> None:
    """Install the skip in LeRobot's episode writer (idempotent; beac-record and beac-teleop call it)."""
    if getattr(dataset_writer.embed_images, "lerobot_embed_images", None) is None:
        dataset_writer.embed_images = _embed_images_if_any(dataset_writer.embed_images)


def _embed_images_if_any(lerobot_embed_images):
    def embed_images(dataset: datasets.Dataset) -> datasets.Dataset:
        if any(require_storage_embed(feature) for feature in dataset.features.values()):
            return lerobot_embed_images(dataset)
        return dataset  # embed_table_storage would leave every column as it is

    embed_images.lerobot_embed_images = lerobot_embed_images
    return embed_images
