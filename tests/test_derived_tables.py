"""A table follows the targets a run has (oca_bench.report.derived): cells of an added target get
a table of their own titled by protocol and datasets, a listed table holding none of the run's
cells is left out with a note, and a table never takes cells of another protocol or source."""

from __future__ import annotations

import pandas as pd
import pytest
from e2e_utils import FAST, compose_cfg, runs_of

from oca_bench.report import derived
from oca_bench.report import paper as paper_mod


def _runs(*keys, variants=("ref", "zero_oca")) -> pd.DataFrame:
    rows = [
        {"baseline": "matr", "variant": v, "protocol": p, "source": s, "target": t}
        for p, s, t in keys
        for v in variants
    ]
    return pd.DataFrame(rows)


def test_an_added_target_gets_a_table_of_its_own():
    runs = _runs(("standard", "seven_scenes", "seven_scenes"), ("standard", "seven_scenes", "tum"))
    names, specs, notes = derived.resolve_tables(["standard"], runs)
    assert names == ["standard", "standard_seven_scenes_to_tum"] and not notes
    spec = specs["standard_seven_scenes_to_tum"]
    assert (spec["protocol"], spec["source"], spec["target"]) == ("standard", "seven_scenes", "tum")
    assert spec["rows"] == {"baselines": ["matr"], "variants": ["ref", "zero_oca"]}
    assert spec["gains_over"] == {"zero_oca": "ref"} and spec["published"] is False
    assert spec["caption"].startswith("Standard: trained on seven_scenes, tested on tum")
    paper_mod.validate_paper_table(spec, stem=spec["name"])


def test_a_listed_table_without_cells_is_left_out_with_a_note():
    names, specs, notes = derived.resolve_tables(
        ["zero_shot"], _runs(("zero_shot", "seven_scenes", "tum"))
    )
    assert names == ["zero_shot_seven_scenes_to_tum"]
    assert len(notes) == 1 and notes[0].startswith("Table 5 (zero_shot: zero_shot")
    assert "evaluated none of its cells" in notes[0]


def test_a_table_never_takes_another_protocols_cells():
    """Item 3: zero-shot TUM cells are not Table 3's fine-tuned TUM cells."""
    runs = _runs(("zero_shot", "seven_scenes", "tum"))
    ft = paper_mod.load_paper_table("fine_tuning_tum")
    assert not derived.holds(ft, runs).any()
    names, _, notes = derived.resolve_tables(["fine_tuning_tum"], runs)
    assert names == ["zero_shot_seven_scenes_to_tum"] and "fine_tuning_tum" in notes[0]
    # an older store without the protocol / source tags: the target alone decides, as before
    old = runs.drop(columns=["protocol", "source"])
    assert derived.holds(ft, old).all()
    assert derived.resolve_tables(["fine_tuning_tum"], old)[0] == ["fine_tuning_tum"]


def test_derived_names_in_a_tables_tag_are_derived_again():
    runs = _runs(("standard", "seven_scenes", "tum"))
    names, specs, _ = derived.resolve_tables(["standard_seven_scenes_to_tum"], runs)
    assert names == ["standard_seven_scenes_to_tum"] and set(specs) == set(names)


def test_an_unknown_source_is_named_as_an_extra_dataset():
    spec = derived.own_table_spec(
        "evaluate", ("zero_shot", "unknown", "tum"), ["matr"], ["base"], "a caption"
    )
    assert spec["extra_names"] == {"datasets": ["unknown"]}
    paper_mod.validate_paper_table(spec, stem="evaluate")


@pytest.fixture(scope="module")
def zero_shot_two_targets(tmp_path_factory):
    """Zero-shot at smoke scale on generated data, targets in two raw formats: ScanNet (Table 5)
    and TUM (no paper table)."""
    from oca_bench.run.experiment import run_experiment

    out = tmp_path_factory.mktemp("targets")
    args = [
        "+experiment=zero_shot",
        "experiment.baselines=[matr]",
        "experiment.variants=[ref,zero_oca]",
        "+data@targets.tum=synthetic",
        "targets.tum.format=tum",
        "targets.tum.domain=tum_like",
        "experiment.targets=[scannet,tum]",
    ]
    summary = run_experiment(compose_cfg([*args, f"paths.outputs={out}", *FAST]))
    return out, summary


def test_zero_shot_on_an_added_target_prints_its_table(zero_shot_two_targets, tmp_path):
    out, summary = zero_shot_two_targets
    assert {c["status"] for c in summary["cells"].values()} == {"finished"}
    client, (parent,) = runs_of(out, "zero_shot", "table")
    assert parent.data.tags["oca_bench.tables"] == "zero_shot,zero_shot_seven_scenes_to_tum"
    text = parent.data.tags["mlflow.note.content"]
    assert "Zero-shot: trained on seven_scenes, tested on tum" in text
    path = client.download_artifacts(
        parent.info.run_id, "tables/zero_shot_seven_scenes_to_tum.csv", str(tmp_path)
    )
    df = pd.read_csv(path)
    assert list(df["method"]) == ["Matr+Ref", "Matr+Zero-OCA"]
    assert (df["target"] == "tum").all() and (df["pairs"] > 0).all()
    assert pd.notna(df.loc[1, "RR_gain"]) and df["IR_paper"].isna().all()
    t5 = pd.read_csv(
        client.download_artifacts(parent.info.run_id, "tables/zero_shot.csv", str(tmp_path))
    )
    matr = t5[t5["baseline"] == "matr"]
    assert (matr.loc[matr["variant"] != "oca", "target"] == "scannet").all()  # no TUM cell


def test_the_tables_cli_rebuilds_derived_tables(zero_shot_two_targets, capsys):
    """`python -m oca_bench.tables` derives them again from the store; `--tables` naming
    another protocol's table leaves it out with a note instead of mislabelling the cells."""
    from oca_bench.report.cli import main

    out, _ = zero_shot_two_targets
    assert main(["--experiment", "zero_shot", "--outputs", str(out)]) == 0
    text = capsys.readouterr().out
    assert "Zero-shot: trained on seven_scenes, tested on tum" in text
    assert (
        main(["--experiment", "zero_shot", "--outputs", str(out), "--tables", "fine_tuning_tum"])
        == 0
    )
    text = capsys.readouterr().out
    assert "fine_tuning_tum: fine_tuning, seven_scenes -> tum) is not shown" in text
    assert "fine-tuned and tested on TUM" not in text and "tested on tum" in text
