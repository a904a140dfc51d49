"""Table 6 (propagation_methods: Matr+OCA, Matr+Simple DDPM, Matr+Simple FM, Diff-Reg) and the
design ablation (ablation_design: softmax vs top-K, normalised vs raw A): composed configs,
chains and keys, validation, the Diff-Reg adapter, and both experiments end to end at
scale=smoke (each ~20 s) with every table row ok."""

from __future__ import annotations

import json
import math
from pathlib import Path

import pandas as pd
import pytest
import torch
from e2e_utils import FAST, compose_cfg, runs_of
from toy_batch import skeleton_kwargs, toy_batch_for_scale

from oca_bench.config import options
from oca_bench.config.schema import UsageError, validate
from oca_bench.models.baselines import adapter_class, build_adapter
from oca_bench.models.baselines.diff_reg import DiffRegAdapter, SmallUNet
from oca_bench.models.skeleton import I2PSkeleton
from oca_bench.oca.forms import ddpm_levels, start_noise
from oca_bench.report.paper import load_paper_table, method_label
from oca_bench.run.experiment import Experiment, run_experiment

TABLE6 = ["Matr+OCA", "Matr+Simple DDPM", "Matr+Simple FM", "Diff-Reg"]


def _experiment(tmp_path, name, *overrides):
    cfg = [f"+experiment={name}", f"paths.outputs={tmp_path}", *FAST, *overrides]
    return Experiment(compose_cfg(cfg))


# ------------------------------------------------------------------ configs, chains, keys


def test_propagation_methods_runs_table_6s_four_cells(tmp_path):
    exp = _experiment(tmp_path, "propagation_methods")
    assert exp.protocol == "fine_tuning"
    chains = {exp.plan.cell_name(c): exp.plan.chain(c) for c in exp.cells}
    assert list(chains) == [
        "matr+oca@tum",
        "matr+simple ddpm@tum",
        "matr+simple fm@tum",
        "diff_reg@tum",
    ]
    oca, ddpm, fm, diff = chains.values()
    # the three Matr rows share the tau = 0 pretraining; each trains its own form after it
    assert oca.chain()[0].key == ddpm.chain()[0].key == fm.chain()[0].key
    assert [s.name for s in ddpm.chain()] == [
        "matr/pretrain",
        "matr+simple_ddpm/continue",
        "matr+simple_ddpm/finetune@tum",
    ]
    assert len({oca.key, ddpm.key, fm.key, diff.key}) == 4
    for chain, form in ((oca, "paper"), (ddpm, "simple_ddpm"), (fm, "simple_fm")):
        assert [s.config["oca"]["form"] for s in chain.chain()[1:]] == [form, form]
    assert [s.kind for s in diff.chain()] == ["pretrain", "finetune"]
    assert all(s.config["oca"] is None for s in diff.chain())
    idents = [exp.plan.eval_identity(c, chains[exp.plan.cell_name(c)]) for c in exp.cells]
    assert [i["oca"] and i["oca"]["form"] for i in idents] == [
        "paper",
        "simple_ddpm",
        "simple_fm",
        None,
    ]
    table = load_paper_table("propagation_methods")
    assert [method_label(b, v) for b, v in (c.split("/") for c in table["cells"])] == TABLE6


def test_variants_without_oca_settings_keep_their_keys(tmp_path):
    """Matr+OCA of the design ablation is the standard experiment's Matr+OCA, key for key:
    a variant's own OCA settings (oca_topk, oca_raw) change only its own chain."""
    design = _experiment(tmp_path, "ablation_design")
    standard = _experiment(tmp_path, "standard")
    by = {c.variant: design.plan.chain(c) for c in design.cells}
    std = next(
        standard.plan.chain(c) for c in standard.cells if (c.baseline, c.variant) == ("matr", "oca")
    )
    assert by["oca"].key == std.key and by["oca"].config["oca"] == std.config["oca"]
    assert set(by["oca"].config["oca"]) == {"T", "tau", "gamma", "omega", "form"}
    assert by["oca_topk"].config["oca"] == {**std.config["oca"], "prune": "topk", "k": 8}
    assert by["oca_raw"].config["oca"] == {**std.config["oca"], "normalise": False}
    assert len({s.chain()[0].key for s in by.values()}) == 1  # one shared pretraining
    assert [s.name for s in by["oca_topk"].chain()] == ["matr/pretrain", "matr+oca_topk/continue"]
    # the switches set globally enter the keys too, and only off their defaults
    same = _experiment(tmp_path, "ablation_design", "oca.prune=softmax", "oca.normalise=true")
    assert same.plan.chain(same.cells[0]).key == by["oca"].key


def test_the_variant_node_of_a_lone_variant_carries_its_oca_settings(tmp_path):
    cfg = compose_cfg(["+experiment=ablation", "variant=simple_fm", f"paths.outputs={tmp_path}"])
    validate(cfg)
    exp = Experiment(cfg)
    assert (
        exp.plan.eval_identity(exp.cells[0], exp.plan.chain(exp.cells[0]))["oca"]["form"]
        == "simple_fm"
    )


def test_bad_settings_are_usage_errors_naming_the_key(monkeypatch):
    def error(overrides):
        with pytest.raises(UsageError) as info:
            validate(compose_cfg(overrides))
        return str(info.value)

    base = ["+experiment=ablation_design", "scale=smoke"]
    assert error([*base, "oca.prune=top"]) == "oca.prune='top': expected one of softmax, topk"
    assert error([*base, "oca.k=0"]).startswith("oca.k=0: expected an int >= 1")
    assert error([*base, "oca.normalise=1"]) == "oca.normalise=1: expected true or false"
    assert "oca.form='ddpm'" in error([*base, "oca.form=ddpm"])
    msg = error(["+experiment=propagation_methods", "experiment.cells=[matr/ref]"])
    assert msg.startswith("experiment.cells[0]='matr/ref': expected 'BASELINE/VARIANT'")
    # a variant's own OCA settings are checked by the same schema, naming the variant's file
    real = options.load_option

    def fake(group, name, composed=None):
        content = real(group, name, composed)
        if name == "oca_topk":
            content = {**content, "oca": {"prune": "topk", "k": -1}}
        return content

    monkeypatch.setattr(options, "load_option", fake)
    assert error(base).startswith("variant/oca_topk.yaml: oca.k=-1: expected an int >= 1")


# ------------------------------------------------------------------ the Diff-Reg adapter


DIMS = dict(fine_dim=8, coarse_dim=16, coarse_grid=(4, 8), num_levels=3)


def test_diff_reg_is_registered_and_its_untrained_unet_is_matr():
    cls = adapter_class("diff_reg")
    assert cls is DiffRegAdapter and cls.label == "Diff-Reg" and cls.schedule == "one_stage"
    assert cls.note and "no metric depth" in cls.note
    ad = build_adapter("diff_reg", **DIMS)
    g = torch.Generator().manual_seed(0)
    img = torch.nn.functional.normalize(torch.randn(11, 16, generator=g), dim=1)
    pcd = torch.nn.functional.normalize(torch.randn(13, 16, generator=g), dim=1)
    out = {}
    d = ad.coarse_distance(img, pcd, out)
    want = torch.sqrt(torch.clamp(2 - 2 * img @ pcd.T, min=0) + 1e-8)
    assert d.shape == (11, 13) and torch.allclose(d, want, atol=1e-6)
    assert out["diff_reg/attention"].shape == (11, 13)
    for shape in ((1, 1), (5, 2), (7, 9)):  # any matrix size
        assert SmallUNet(3, 4)(torch.randn(1, 3, *shape)).shape == (1, 1, *shape)


def test_diff_reg_denoising_equals_a_literal_ddim_loop():
    torch.manual_seed(1)
    ad = DiffRegAdapter(steps=3, channels=4, **DIMS).double()
    torch.nn.init.normal_(ad.unet.out.weight, std=0.3)  # a U-Net that changes something
    S = torch.rand(6, 7, dtype=torch.float64) * 2 - 1
    got = ad.denoise(S)
    a = ddpm_levels(3)
    eps = start_noise(6, 7, S)
    A = math.sqrt(a[0]) * S + math.sqrt(1 - a[0]) * eps
    want = [A]
    for k in range(3):
        inp = torch.stack([A, S, torch.full_like(S, math.sqrt(1 - a[k]))])[None]
        x0 = S + ad.unet(inp)[0, 0]
        e = (A - math.sqrt(a[k]) * x0) / math.sqrt(1 - a[k])
        A = math.sqrt(a[k + 1]) * x0 + math.sqrt(1 - a[k + 1]) * e
        want.append(A)
    assert len(got) == 4
    for u, v in zip(got, want):
        assert (u - v).abs().max() < 1e-10
    assert (got[-1] - S).abs().max() > 1e-3 and torch.equal(ad.denoise(S)[-1], got[-1])


def test_diff_reg_trains_a_few_steps_and_its_loss_decreases():
    """Only the U-Net learns here (everything else frozen), through the skeleton's losses."""
    batch = toy_batch_for_scale("smoke", 0)
    torch.manual_seed(0)
    model = I2PSkeleton(adapter="diff_reg", adapter_kwargs={}, **skeleton_kwargs("smoke"))
    model.train()
    for p in model.parameters():
        p.requires_grad_(False)
    for p in model.adapter.parameters():
        p.requires_grad_(True)
    opt = torch.optim.Adam(model.adapter.parameters(), lr=3e-3)
    losses = []
    for _ in range(8):
        out = model(batch)
        terms = model.loss(out, batch)
        opt.zero_grad()
        terms["loss"].backward()
        opt.step()
        losses.append(float(terms["loss"].detach()))
    assert all(math.isfinite(v) for v in losses)
    assert losses[-1] < losses[0] - 0.02, losses
    model.eval()
    with torch.no_grad():
        res = model(batch)
    assert res["coarse_img_idx"].numel() > 0 and "corr_uv" in res


# ------------------------------------------------------------------ end to end, scale=smoke


def _table(out, name: str, summary: dict) -> pd.DataFrame:
    client, _ = runs_of(out, name)
    path = client.download_artifacts(
        summary["parent_run_id"], f"tables/{name}.csv", str(out / "dl")
    )
    return pd.read_csv(path)


def test_propagation_methods_end_to_end(tmp_path):
    summary = run_experiment(
        compose_cfg(
            [
                "+experiment=propagation_methods",
                f"paths.outputs={tmp_path}",
                *FAST,
                "tracking.overlay_pairs=1",  # the attention maps are checked
            ]
        )
    )
    assert all(r["status"] == "finished" for r in summary["cells"].values()), summary["cells"]
    df = _table(tmp_path, "propagation_methods", summary)
    assert list(df["method"]) == TABLE6 and (df["status"] == "ok").all()
    assert df["IR_paper"].tolist() == [0.703, 0.465, 0.448, 0.623]
    # every alternative's gain is over Matr+OCA on the same pairs (paper: 0.465 - 0.703), Diff-Reg
    # across baselines; each with a verdict on the paper's claim (its values' differences)
    assert df["IR_gain_paper"].tolist()[1:] == pytest.approx([0.465 - 0.703, 0.448 - 0.703, -0.08])
    assert df["IR_gain"].notna().tolist() == [False, True, True, True]
    assert df["verdict"].notna().tolist() == [False, True, True, True]
    assert set(df["RR_verdict"].dropna()) <= {
        "reproduced",
        "contradicted",
        "smaller than printed",
        "inconclusive",
    }
    assert "Table 6" in summary["table"] and "gain vs Matr+OCA" in summary["table"]
    client, evals = runs_of(tmp_path, "propagation_methods", "eval")
    forms = {r.data.tags["oca_bench.variant"]: r.data.params.get("oca.form") for r in evals}
    assert forms == {"oca": "paper", "simple_ddpm": "simple_ddpm", "simple_fm": "simple_fm",
                     "base": "paper"}  # fmt: skip
    for r in evals:  # Fig. 7's maps beside the curves wherever OCA's slot ran
        arts = {a.path for a in client.list_artifacts(r.info.run_id, "plots")}
        has_oca = r.data.tags["oca_bench.variant"] != "base"
        assert ("plots/oca_attention_maps.png" in arts) is has_oca, arts
        assert ("plots/oca_attention.png" in arts) is has_oca


def test_ablation_design_end_to_end(tmp_path):
    summary = run_experiment(
        compose_cfg(["+experiment=ablation_design", f"paths.outputs={tmp_path}", *FAST])
    )
    assert all(r["status"] == "finished" for r in summary["cells"].values()), summary["cells"]
    assert len(summary["stages_trained"]) == 4  # one pretraining, three continues
    df = _table(tmp_path, "ablation_design", summary)
    assert list(df["method"]) == ["Matr+OCA", "Matr+OCA-topK", "Matr+OCA-raw"]
    assert (df["status"] == "ok").all() and df["IR_paper"].isna().all()
    for m in ("IR", "RR"):  # paired gains over Matr+OCA, with intervals
        assert df[f"{m}_gain"].notna().tolist() == [False, True, True]
        assert df[f"{m}_gain_lo"].notna().tolist() == [False, True, True]
        assert df[f"{m}_verdict"].notna().tolist() == [False, True, True]  # Sec. 4.2's argument
    client, _ = runs_of(tmp_path, "ablation_design")
    got = client.download_artifacts(summary["parent_run_id"], "claims.json", str(tmp_path / "c"))
    claims = json.loads(Path(got).read_text())
    assert {(c["variant"], c["metric"], c["paper_sign"]) for c in claims} == {
        (v, m, "-") for v in ("oca_topk", "oca_raw") for m in ("IR", "RR")
    }
    _, evals = runs_of(tmp_path, "ablation_design", "eval")
    params = {r.data.tags["oca_bench.variant"]: r.data.params for r in evals}
    assert params["oca_topk"]["oca.prune"] == "topk" and params["oca_topk"]["oca.k"] == "8"
    assert params["oca_raw"]["oca.normalise"] == "False" and "oca.prune" not in params["oca"]


def test_experiment_description_names_the_variants_and_cells():
    from oca_bench.run.run_info import experiment_description

    text = experiment_description(compose_cfg(["+experiment=propagation_methods"]))
    assert "- variants: X+OCA, X+Simple DDPM, X+Simple FM, X" in text
    assert "- cells: Matr+OCA, Matr+Simple DDPM, Matr+Simple FM, Diff-Reg" in text
