"""fast_save: LeRobot's episode writer skips its per-frame image pass only where there are no images."""

import datasets
import numpy as np
import pyarrow.parquet as pq
from lerobot.datasets import dataset_writer
from lerobot.datasets.lerobot_dataset import LeRobotDataset

from lerobot_beac import fast_save

FEATURES = {
    "observation.state": {"dtype": "float32", "shape": (14,), "names": None},
    "action": {"dtype": "float32", "shape": (4,), "names": None},
    "mode": {"dtype": "float32", "shape": (1,), "names": None},
}


def lerobot_embed_images():
    current = dataset_writer.embed_images
    return getattr(current, "lerobot_embed_images", current)


def write(root, embed_images, monkeypatch):
    monkeypatch.setattr(dataset_writer, "embed_images", embed_images)
    g = np.random.default_rng(0)
    dataset = LeRobotDataset.create("local/fast_save", fps=30, root=root, features=FEATURES, use_videos=False)
    for length in (40, 25):
        for _ in range(length):
            frame = {key: g.normal(size=f["shape"]).astype(np.float32) for key, f in FEATURES.items()}
            dataset.add_frame({**frame, "task": "push"})
        dataset.save_episode()
    dataset.finalize()
    return sorted((root / "data").rglob("*.parquet"))


def test_a_dataset_without_images_is_written_the_same_without_the_pass(tmp_path, monkeypatch):
    lerobot = lerobot_embed_images()
    calls = []

    def counted(dataset):
        calls.append(len(dataset))
        return lerobot(dataset)

    reference = write(tmp_path / "lerobot", counted, monkeypatch)
    assert calls == [40, 25]  # LeRobot's pass ran, once per episode
    calls.clear()
    skipped = write(tmp_path / "skipped", fast_save._embed_images_if_any(counted), monkeypatch)
    assert calls == []
    assert [p.relative_to(tmp_path / "skipped") for p in skipped] == [
        p.relative_to(tmp_path / "lerobot") for p in reference
    ]
    for a, b in zip(reference, skipped, strict=True):
        assert pq.read_table(a).equals(pq.read_table(b))


def test_a_dataset_with_images_takes_lerobots_own_pass():
    calls = []
    embed = fast_save._embed_images_if_any(lambda ds: calls.append(ds) or ds)
    with_image = datasets.Dataset.from_dict(
        {"image": [None], "x": [1.0]},
        features=datasets.Features(image=datasets.Image(), x=datasets.Value("float32")),
    )
    without = datasets.Dataset.from_dict({"x": [1.0]})
    assert embed(without) is without and calls == []
    assert embed(with_image) is with_image and calls == [with_image]


def test_installing_is_idempotent(monkeypatch):
    monkeypatch.setattr(dataset_writer, "embed_images", lerobot_embed_images())
    fast_save.skip_embedding_without_images()
    installed = dataset_writer.embed_images
    fast_save.skip_embedding_without_images()
    assert dataset_writer.embed_images is installed
    assert installed.lerobot_embed_images is lerobot_embed_images()
