"""experiment.seeds: one chain per training seed, the seed in the stage keys, each seed's
pretraining shared by its variants, and tables over seeds and pairs."""

from e2e_utils import FAST, compose_cfg, runs_of

from oca_bench.run.experiment import Experiment, run_experiment

TINY = ["+experiment=standard", *FAST, "experiment.baselines=[matr]"]


def test_seeds_enter_stage_keys_and_share_pretraining(tmp_path):
    exp = Experiment(
        compose_cfg(
            [
                *TINY,
                "experiment.variants=[base,ref]",
                "experiment.seeds=[0,1]",
                f"paths.outputs={tmp_path}",
            ]
        )
    )
    assert [(c.variant, c.seed) for c in exp.cells] == [
        ("base", 0),
        ("ref", 0),
        ("base", 1),
        ("ref", 1),
    ]
    chains = {(c.variant, c.seed): exp.plan.chain(c) for c in exp.cells}
    pre = {s: chains["base", s].key for s in (0, 1)}
    assert pre[0] != pre[1]  # the seed is part of the key
    for s in (0, 1):  # X+Ref of a seed continues that seed's pretraining
        assert chains["ref", s].parent.key == pre[s]
    names = {exp.plan.cell_name(c) for c in exp.cells}
    assert names == {
        "matr@seven_scenes#s0",
        "matr+ref@seven_scenes#s0",
        "matr@seven_scenes#s1",
        "matr+ref@seven_scenes#s1",
    }
    default = Experiment(compose_cfg([*TINY, f"paths.outputs={tmp_path}"]))
    assert {c.seed for c in default.cells} == {int(default.cfg.seed)}  # one seed by default


def test_two_seeds_table_rests_on_both(tmp_path):
    summary = run_experiment(
        compose_cfg(
            [
                *TINY,
                "experiment.variants=[base]",
                "experiment.seeds=[0,1]",
                f"paths.outputs={tmp_path}",
            ]
        )
    )
    assert len(summary["stages_trained"]) == 2
    _, evals = runs_of(tmp_path, "standard", "eval")
    assert sorted(r.data.params["seed"] for r in evals) == ["0", "1"]
    row = [x for x in summary["table"].splitlines() if x.startswith("| Matr |")][0]
    assert "| 3 x 2 |" in row  # 3 test pairs, 2 seeds
    assert "2 training seeds" in summary["table"]
