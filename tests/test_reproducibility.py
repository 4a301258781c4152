"""A hybrid dataset's content digest: the same demos give the same digest whenever, wherever and
by however many processes they were written; one changed value gives another; and a training run
records the digest of the episodes it read, so two results can be traced to the same data."""

import hashlib
import shutil
import subprocess
import sys

import h5py
import pytest
import torch

from sphinx_lab import generate
from sphinx_lab.ablation.report import threads_text
from sphinx_lab.data.reader import HybridDataset
from sphinx_lab.data.synthetic import write_synthetic_dataset
from sphinx_lab.errors import DatasetError
from sphinx_lab.train import load_checkpoint, preset, run


def _file_sha(path) -> str:
    return hashlib.sha256(open(path, "rb").read()).hexdigest()


def test_digest_ignores_when_the_file_was_written_and_sees_one_changed_pixel(tmp_path):
    a = write_synthetic_dataset(str(tmp_path / "a.h5"), episodes=3, num_points=64, seed=5)
    b = str(tmp_path / "b.h5")
    shutil.copy(a, b)
    with h5py.File(b, "r+") as f:  # written at another time, by other package versions
        f.attrs["created"] = "1999-01-01T00:00:00+0000"
        f.attrs["package_versions"] = '{"numpy": "0.0"}'
    assert _file_sha(a) != _file_sha(b)
    da, db = HybridDataset(a), HybridDataset(b)
    assert da.attrs["created"] != db.attrs["created"]
    assert da.content_digest() == db.content_digest()

    c = str(tmp_path / "c.h5")
    shutil.copy(a, c)
    name = HybridDataset(c).names[1]
    with h5py.File(c, "r+") as f:  # one colour channel of one point of one step of episode 1
        d = f["episodes"][name]["points_rgb"]
        d[0, 0, 0] = (int(d[0, 0, 0]) + 1) % 256
    dc = HybridDataset(c)
    assert dc.content_digest() != da.content_digest()
    changed = [i for i in range(3) if dc.episode_digest(i) != da.episode_digest(i)]
    assert changed == [1]
    assert dc.content_digest(1) == da.content_digest(1)  # a run on episode 0 alone read the same data


def test_digest_of_a_prefix_equals_the_digest_of_a_file_holding_only_those_episodes(tmp_path):
    three = HybridDataset(write_synthetic_dataset(str(tmp_path / "3.h5"), episodes=3, num_points=64, seed=0))
    two = HybridDataset(write_synthetic_dataset(str(tmp_path / "2.h5"), episodes=2, num_points=64, seed=0))
    other = HybridDataset(write_synthetic_dataset(str(tmp_path / "o.h5"), episodes=2, num_points=64, seed=1))
    assert three.content_digest(2) == two.content_digest()
    assert three.content_digest() != two.content_digest()
    assert other.content_digest() != two.content_digest()
    assert three.content_digest(0) != three.content_digest(1)
    with pytest.raises(DatasetError, match="has 3 committed episodes, not 4"):
        three.content_digest(4)


def test_a_training_run_records_the_digest_of_what_it_read(synthetic_dataset, tmp_path):
    out = str(tmp_path / "run")
    res = run(preset("smoke", dataset=synthetic_dataset, out=out, progress=False, threads=1, **{"optim.steps": 2}))
    hd = HybridDataset(synthetic_dataset)
    assert res["data_digest"] == hd.content_digest(res["dataset"]["episodes"])
    assert load_checkpoint(out)["data_digest"] == res["data_digest"]
    assert res["threads"] == 1 and res["torch"]


@pytest.mark.sim
@pytest.mark.parametrize("backend", ["pybullet", "maniskill"])
def test_generation_is_reproducible_across_processes_and_worker_counts(tmp_path, backend):
    """The same request in this process (1 worker) and in a fresh one (2 workers) stores the same
    demos, value for value: a dataset made again in a later session, or resumed, is the one made
    before. With 2 workers the second demo is its process's first; with 1 it follows another demo
    on the same env, so a backend whose reset leaves state behind (ManiSkill's PhysX contact cache,
    before its scene was rebuilt at each reset) fails here."""
    kw = dict(task="can", backend=backend, episodes=2, progress=False)
    a = str(tmp_path / "a.h5")
    generate.run(generate.GenerateConfig(out=a, workers=1, **kw))
    b = str(tmp_path / "b.h5")
    code = f"from sphinx_lab import generate; generate.run(generate.GenerateConfig(out={b!r}, workers=2, **{kw!r}))"
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=600)
    da, db = HybridDataset(a), HybridDataset(b)
    assert [m["seed"] for m in da.meta] == [m["seed"] for m in db.meta]
    assert [da.episode_digest(i) for i in range(2)] == [db.episode_digest(i) for i in range(2)]
    assert da.content_digest() == db.content_digest()


def test_training_in_a_fresh_process_at_the_same_thread_count_gives_the_same_weights(synthetic_dataset, tmp_path):
    kw = {"dataset": synthetic_dataset, "progress": False, "threads": 1, "optim.steps": 6}
    run(preset("smoke", out=str(tmp_path / "here"), **kw))
    code = f"from sphinx_lab.train import preset, run; run(preset('smoke', out={str(tmp_path / 'there')!r}, **{kw!r}))"
    subprocess.run([sys.executable, "-c", code], check=True, capture_output=True, timeout=300)
    a, b = load_checkpoint(str(tmp_path / "here")), load_checkpoint(str(tmp_path / "there"))
    assert a["data_digest"] == b["data_digest"]
    for k in a["ema"]:
        assert torch.equal(a["ema"][k], b["ema"][k]), k


def test_the_protocol_counts_the_thread_counts_it_trained_with():
    evals = [{"train_result": {"threads": 2}}] * 3 + [{"train_result": {"threads": 1}}, {"train_result": {}}, {}]
    text = threads_text(evals)
    counts = "1 in 1 cell-seed(s), 2 in 3 cell-seed(s), not recorded in 2 cell-seed(s);"
    assert text.startswith(f"Torch threads per training: {counts}")
    assert threads_text([]) == ""
    assert threads_text([{"train_result": {"threads": 16}}, {"train_result": {"threads": 2}}]).startswith(
        "Torch threads per training: 2 in 1 cell-seed(s), 16 in 1 cell-seed(s);"
    )
