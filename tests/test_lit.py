"""The LightningModule: fit / test on toy pairs, records, OCA switching, checkpoints, NaN guard."""

import math

import lightning as L
import pytest
import torch
from torch.utils.data import DataLoader
from toy_batch import scale_config, toy_batch_for_scale

from oca_bench.models.lit import I2PLitModule, NonFiniteLossError

OCA_ON = {"T": 3, "tau": 0.1, "gamma": 2.0, "omega": 0.1, "form": "paper", "enabled": True}
# the settings the experiment passes from the config (scale.train, scale.eval, tracking); here
# 2D3D-MATR's optimiser and PnP
LIT = {
    "lr": 1e-4,
    "weight_decay": 1e-6,
    "lr_decay": 0.95,
    "pnp_iterations": 50000,
    "pnp_reprojection_px": 8.0,
    "pnp_method": "ransac",
    "pnp_refine": False,
    "num_examples": 4,
}


@pytest.fixture(scope="module")
def batches():
    return [toy_batch_for_scale("smoke", s) for s in (0, 1)]


def loader(batches):
    return DataLoader(batches, batch_size=1, collate_fn=lambda x: x[0])


def trainer(**kw):
    args = dict(
        accelerator="cpu",
        devices=1,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        num_sanity_val_steps=0,
    )
    args.update(kw)
    return L.Trainer(**args)


def make_module(**kw):
    return I2PLitModule(**scale_config("smoke")["model"], **{**LIT, **kw})


def test_fit_then_test_records_metrics_examples(batches):
    torch.manual_seed(0)
    module = make_module(oca={**OCA_ON, "trace": True}, num_examples=1)
    trainer(max_epochs=1).fit(module, loader(batches))  # as a stage: no validation loader
    t = trainer()
    t.test(module, loader(batches))
    assert len(module.test_records) == 2
    rec = module.test_records[0]
    for k in ("scene", "pair_id", "IR", "RR", "RRE", "RTE", "PIR", "n_corr", "rmse"):
        assert k in rec
    assert rec["RR"] in (0.0, 1.0) and 0.0 <= rec["IR"] <= 1.0
    assert module.test_metrics["num_scenes"] == 2  # toy0 and toy1
    assert "toy0/IR" in module.test_metrics and "IR" in module.test_metrics
    ex = module.test_examples[0]
    assert len(module.test_examples) == 1
    assert ex["image"].dtype.name == "uint8" and ex["image"].shape == (48, 64, 3)
    assert ex["corr_uv"].shape == (rec["n_corr"], 2) and ex["inliers"].shape == (rec["n_corr"],)
    assert isinstance(ex["oca_trace"], list) and len(ex["oca_trace"]) >= 3  # per OCA step
    assert "test/IR" in t.callback_metrics


def test_checkpoint_loads_with_oca_on_and_off(batches, tmp_path):
    module = make_module()
    t = trainer(max_steps=1, limit_val_batches=0)
    t.fit(module, loader(batches))
    path = tmp_path / "m.ckpt"
    t.save_checkpoint(path)
    off = I2PLitModule.load_from_checkpoint(path)
    on = I2PLitModule.load_from_checkpoint(path, oca=OCA_ON)
    assert off.oca is None and on.oca is not None and on.oca.T == 3
    for (k1, v1), (k2, v2) in zip(off.state_dict().items(), on.state_dict().items()):
        assert k1 == k2 and torch.equal(v1, v2)
    b = batches[0]
    off.eval(), on.eval()
    with torch.no_grad():
        a, c = off(b, match=False), on(b, match=False)
    torch.testing.assert_close(a["img_feats_f"], c["img_feats_f"])
    assert not torch.allclose(a["img_feats_c"], c["img_feats_c"])
    assert not hasattr(on, "set_oca") and not hasattr(on.model, "set_oca")
    # other OCA settings: a new module with them + the state dict (strict, both ways)
    again = I2PLitModule(**{**on.hparams, "oca": None}).eval()
    again.load_state_dict(on.state_dict())
    traced = I2PLitModule(**{**off.hparams, "oca": {**OCA_ON, "trace": True}}).eval()
    traced.load_state_dict(off.state_dict())
    assert again.oca is None and traced.oca.trace
    with torch.no_grad():
        torch.testing.assert_close(again(b, match=False)["img_feats_c"], a["img_feats_c"])
        t = traced(b, match=False)
    torch.testing.assert_close(t["img_feats_c"], c["img_feats_c"])
    assert len(t["oca_trace"]) == 4 and "oca_trace" not in c


def test_config_settings_are_required():
    """lr, PnP settings, ...: no defaults that would copy the config's values."""
    for key in LIT:
        with pytest.raises(TypeError, match=key):
            I2PLitModule(
                **scale_config("smoke")["model"], **{k: v for k, v in LIT.items() if k != key}
            )


def test_non_finite_loss_raises(batches):
    module = make_module()
    with torch.no_grad():
        module.model.point_backbone.out_proj.weight.fill_(math.nan)
    with pytest.raises(NonFiniteLossError, match=r"step 0 .*loss term"):
        trainer(max_steps=1, limit_val_batches=0).fit(module, loader(batches))


def test_optimiser_schedule():
    module = make_module(lr=2e-4, weight_decay=1e-6, lr_decay=0.9)
    conf = module.configure_optimizers()
    opt, sched = conf["optimizer"], conf["lr_scheduler"]["scheduler"]
    assert isinstance(opt, torch.optim.Adam) and opt.defaults["weight_decay"] == 1e-6
    opt.step()
    sched.step()
    assert opt.param_groups[0]["lr"] == pytest.approx(1.8e-4)
    assert conf["lr_scheduler"]["interval"] == "epoch"
    with pytest.raises(ValueError, match="unknown keys"):
        make_module(oca={"T": 3, "bogus": 1})


@pytest.mark.slow
def test_learning_raises_fine_ir_and_lowers_loss(batches):
    """Training on two toy pairs lowers the loss and lifts the fine IR far above its start.

    The fine features leave their initial plateau (cos ~ 0.5 everywhere) after ~150 steps at
    smoke scale, so this runs 400 steps (~40 s on one core) rather than 100.
    """
    torch.manual_seed(0)
    module = make_module(lr=1e-3)

    def evaluate():
        module.eval()
        irs, losses = [], []
        with torch.no_grad():
            for b in batches:
                rec, _, terms = module._evaluate(b, with_loss=True)
                irs.append(rec["IR"])
                losses.append(float(terms["loss"]))
        module.train()
        return sum(irs) / len(irs), sum(losses) / len(losses)

    ir0, loss0 = evaluate()
    trainer(max_steps=400, limit_val_batches=0).fit(module, loader(batches * 200))
    ir1, loss1 = evaluate()
    assert loss1 < 0.5 * loss0, (loss0, loss1)
    assert ir1 > ir0 + 0.1 and ir1 > 3 * ir0, (ir0, ir1)


@pytest.mark.parametrize("baseline", ["flow_i2p", "ldf_i2p", "bridge", "ca_i2p"])
def test_two_stage_baseline_starts_from_the_matr_stage(baseline):
    """Stage 2 of a two-stage baseline (or of a one-stage one in scale.train.start_from_matr)
    loads Matr's weights; only its own tensors stay fresh."""
    from oca_bench.run.stage_cache import StageFailed
    from oca_bench.run.stages import ADAPTER_PREFIX, load_parent_weights

    torch.manual_seed(0)
    matr = make_module(baseline="matr")
    module = make_module(baseline=baseline)
    fresh = load_parent_weights(module, matr.state_dict(), f"{baseline}/pretrain")
    assert all(k.startswith(ADAPTER_PREFIX) for k in fresh)
    assert bool(fresh) == (baseline != "ldf_i2p")  # e.g. the C-flow layers; the LDF proxy: none
    own = module.state_dict()
    for k, v in matr.state_dict().items():
        assert torch.equal(own[k], v), k
    extra = set(own) - set(matr.state_dict())  # the baseline's tensors (BN counters included)
    assert set(fresh) <= extra and all(k.startswith(ADAPTER_PREFIX) for k in extra)
    # anything but the baseline's own tensors missing, or a tensor left over: the stage fails
    partial = {k: v for k, v in matr.state_dict().items() if "image_backbone" not in k}
    with pytest.raises(StageFailed, match="missing"):
        load_parent_weights(make_module(baseline=baseline), partial, "x")
    with pytest.raises(StageFailed, match="unexpected"):
        load_parent_weights(matr, {**module.state_dict(), "model.extra.w": torch.zeros(1)}, "x")
