"""Cross-simulator transfer (issue 17): the xyz-only point tokens, the checkpoint compatibility of
the default model, and the ``transfer`` ablation's grid (eval backend, colour jitter, xyz-only)."""

import pytest
import torch

from sphinx_lab import train
from sphinx_lab.errors import ConfigError
from sphinx_lab.policies.waypoint import WaypointPolicy, WaypointPolicyConfig

TINY = dict(n_layer=1, n_embd=32, n_head=2, num_points=40, dropout=0.0, attn_dropout=0.0)


def _inputs(seed=0, B=2, N=40):
    g = torch.Generator().manual_seed(seed)
    return torch.rand(B, N, 3, generator=g) * 0.2, torch.rand(B, N, 3, generator=g), torch.randn(B, 7, generator=g)


def _outputs_equal(a, b) -> bool:
    return all(torch.equal(a[k], b[k]) for k in a)


def test_xyz_only_model_ignores_rgb_default_model_reads_it():
    xyz, rgb, prop = _inputs()
    other_rgb = 1.0 - rgb  # very different colours, same points
    torch.manual_seed(0)
    xyz_only = WaypointPolicy(WaypointPolicyConfig(**TINY, point_features="xyz")).eval()
    torch.manual_seed(0)
    default = WaypointPolicy(WaypointPolicyConfig(**TINY)).eval()
    with torch.no_grad():
        assert _outputs_equal(xyz_only(xyz, rgb, prop), xyz_only(xyz, other_rgb, prop))
        assert _outputs_equal(xyz_only(xyz, rgb, prop), xyz_only(xyz, torch.zeros_like(rgb), prop))
        a, b = default(xyz, rgb, prop), default(xyz, other_rgb, prop)
    assert not torch.allclose(a["salient_logit"], b["salient_logit"])
    # ... while the positions still matter to the xyz-only model
    with torch.no_grad():
        assert not torch.allclose(
            xyz_only(xyz, rgb, prop)["salient_logit"], xyz_only(xyz + 0.05 * rgb, rgb, prop)["salient_logit"]
        )
    assert default.point_embed.weight.shape == (32, 6) and xyz_only.point_embed.weight.shape == (32, 3)
    with pytest.raises(ConfigError, match="point_features"):
        WaypointPolicyConfig(**TINY, point_features="rgb")


def test_default_checkpoint_config_unchanged_and_old_checkpoints_load():
    pcfg = WaypointPolicyConfig(**TINY)
    stored = train.checkpoint_policy_config(pcfg)
    assert "point_features" not in stored  # a default model's checkpoint (and its hash) is what it was
    assert train.checkpoint_policy_config(WaypointPolicyConfig(**TINY, point_features="xyz"))["point_features"] == "xyz"
    torch.manual_seed(0)
    model = WaypointPolicy(pcfg)
    ckpt = {"policy_config": stored, "ema": model.state_dict(), "model": model.state_dict()}
    back = train.policy_from_checkpoint(ckpt)  # a checkpoint written before the field existed
    assert back.cfg.point_features == "xyzrgb"
    xyz, rgb, prop = _inputs(1)
    with torch.no_grad():
        assert _outputs_equal(back(xyz, rgb, prop), model.eval()(xyz, rgb, prop))
    xyz_cfg = WaypointPolicyConfig(**TINY, point_features="xyz")
    m2 = WaypointPolicy(xyz_cfg)
    back2 = train.policy_from_checkpoint({"policy_config": train.checkpoint_policy_config(xyz_cfg), "ema": m2.state_dict()})
    assert back2.cfg.point_features == "xyz"


def test_transfer_ablation_cells():
    from ablations import transfer
    from sphinx_lab.ablation import expand

    ab = transfer.ABLATION
    assert ab.paper == {} and "no cross-simulator table" in ab.paper_source
    for budget in ("smoke", "teach"):
        cells = expand(ab, ab.budget(budget), base={"backend": "pybullet"})  # --backend has no effect here
        by_name = {c.name: c.cfg for c in cells}
        tasks = ("can",) if budget == "smoke" else ("can", "square")
        assert len(cells) == len(tasks) * 3 * 2 * 2 * ab.budget(budget).seeds
        for name, cfg in by_name.items():
            task, method, train_on, eval_on = name.split("-")
            assert cfg.task == task and cfg.backend == train_on and cfg.gen.backend == train_on
            assert cfg.eval_backend == eval_on and cfg.eval.backend == eval_on
            assert cfg.dataset_request()["backend"] == train_on
            assert cfg.train.policy.method == "sphinx" and cfg.train.data.alpha == 0.2
            jitter = (
                cfg.train.data.color_brightness,
                cfg.train.data.color_contrast,
                cfg.train.data.color_saturation,
                cfg.train.data.color_hue,
            )
            if method == "sphinx_jitter":
                assert all(v > 0 for v in jitter)
            else:
                assert jitter == (0.0, 0.0, 0.0, 0.0)
            assert cfg.train.policy.point_features == ("xyz" if method == "sphinx_xyz" else "xyzrgb")
        assert any(c.eval.backend != c.backend for c in by_name.values())
        assert any(c.eval.backend == c.backend for c in by_name.values())
        # cells that differ only in the evaluation backend share one trained model, the others do not
        for t in tasks:
            for m in transfer.METHODS:
                for b in transfer.BACKENDS:
                    same, cross = by_name[transfer.cell(t, m, b, b)], by_name[transfer.cell(t, m, b, transfer.OTHER[b])]
                    assert same.model_key() == cross.model_key()
        keys = {c.model_key() for c in by_name.values()}
        assert len(keys) == len(tasks) * 3 * 2
    # the smoke budget stays tiny
    smoke = ab.budget("smoke")
    cfg = expand(ab, smoke)[0].cfg
    assert cfg.demos <= 2 and cfg.eval.episodes == 1 and cfg.eval.max_steps == 40 and cfg.train.optim.steps == 20
    teach = ab.budget("teach")
    assert teach.seeds == 2 and teach.eval_episodes == 50
