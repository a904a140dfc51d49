"""A sixth baseline from outside the package: one module (a BaselineAdapter subclass, registered
by an ``oca_bench.baselines`` entry point) and one ``baseline/<name>.yaml`` in the user's own
folder, found through ``hydra.searchpath``. Nothing under oca_bench/ is touched."""

from __future__ import annotations

import csv
import io
import re
import sys
import textwrap
import time
from pathlib import Path

import pytest
import torch
from e2e_utils import cli_inproc, runs_of

from oca_bench.config import options
from oca_bench.config.preflight import check_command_line
from oca_bench.config.schema import UsageError
from oca_bench.models.baselines import adapter_class, available_adapters, build_adapter
from oca_bench.models.baselines import base as registry

TOY_MODULE = '''
"""Toy-6: Matr with a learned per-channel scale on the image's coarse features."""

import torch
from torch import nn

from oca_bench.models.baselines import BaselineAdapter


class ToySixAdapter(BaselineAdapter):
    name = "toy_six"
    label = "Toy-6"
    schedule = "one_stage"

    def __init__(self, init_scale: float = 1.0, **dims):
        super().__init__(**dims)
        self.scale = nn.Parameter(torch.full((self.coarse_dim,), float(init_scale)))

    def coarse_features(self, out: dict) -> dict:
        out["img_feats_c"] = out["img_feats_c"] * self.scale
        return out
'''


def write_plugin(root: Path, entry_point: str = "toy_six = toy_six:ToySixAdapter") -> Path:
    """The user's folder: ``toy_six.py``, a dist-info with the entry point, and
    ``conf/baseline/toy_six.yaml``; returns the conf folder."""
    (root / "toy_six.py").write_text(TOY_MODULE)
    dist = root / "toy_six-0.1.dist-info"
    dist.mkdir()
    (dist / "METADATA").write_text("Metadata-Version: 2.1\nName: toy-six\nVersion: 0.1\n")
    (dist / "entry_points.txt").write_text(f"[oca_bench.baselines]\n{entry_point}\n")
    conf = root / "conf"
    (conf / "baseline").mkdir(parents=True)
    (conf / "baseline" / "toy_six.yaml").write_text(
        textwrap.dedent(
            """\
            # Toy-6: the adapter's keyword arguments (label and schedule are its class's).
            name: toy_six
            adapter:
              init_scale: 1.0
            """
        )
    )
    return conf


@pytest.fixture
def plugin(tmp_path, monkeypatch):
    """The plugin folder on sys.path, with a registry that forgets it afterwards."""
    conf = write_plugin(tmp_path)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.setattr(registry, "_LOADED_ENTRY_POINTS", set())
    yield conf
    sys.modules.pop("toy_six", None)


def test_entry_point_registers_the_sixth_baseline(plugin):
    cls = adapter_class("toy_six")
    assert (cls.name, cls.label, cls.schedule, cls.note) == ("toy_six", "Toy-6", "one_stage", None)
    assert "toy_six" in available_adapters()
    ad = build_adapter("toy_six", init_scale=2.0, fine_dim=8, coarse_dim=16, coarse_grid=(4, 8))
    out = ad.coarse_features({"img_feats_c": torch.ones(3, 16), "pcd_feats_c": torch.ones(2, 16)})
    assert torch.equal(out["img_feats_c"], torch.full((3, 16), 2.0))
    assert [n for n, _ in ad.named_parameters()] == ["scale"]


def test_without_the_search_path_the_yaml_is_not_an_option(plugin):
    assert "toy_six" not in options.available("baseline")
    with pytest.raises(UsageError, match="unknown baseline 'toy_six'"):
        options.load_option("baseline", "toy_six")
    with options.searching(options.command_line_search_path([f"hydra.searchpath=[{plugin}]"])):
        assert "toy_six" in options.available("baseline")
        assert options.load_option("baseline", "toy_six") == {
            "name": "toy_six",
            "adapter": {"init_scale": 1.0},
        }


def test_preflight_follows_hydra_searchpath(plugin):
    job = ["+experiment=standard", "scale=smoke", "experiment.baselines=[matr,toy_six]"]
    with pytest.raises(UsageError, match="toy_six"):
        check_command_line(job)
    assert check_command_line([*job, f"hydra.searchpath=[file://{plugin}]"]) == 1
    with pytest.raises(UsageError, match="toy_sixx"):
        check_command_line(
            [*job[:2], "experiment.baselines=[toy_sixx]", f"hydra.searchpath=[file://{plugin}]"]
        )


@pytest.mark.parametrize(
    "entry_point, message",
    [
        ("toy_six = toy_six:NoSuchClass", "cannot be imported"),
        ("toy_seven = toy_six:ToySixAdapter", "no adapter named 'toy_seven'"),
        ("toy_six = toy_six_missing", "cannot be imported"),
    ],
)
def test_a_broken_entry_point_is_named(tmp_path, monkeypatch, entry_point, message):
    write_plugin(tmp_path, entry_point)
    monkeypatch.syspath_prepend(str(tmp_path))
    monkeypatch.setattr(registry, "_REGISTRY", dict(registry._REGISTRY))
    monkeypatch.setattr(registry, "_LOADED_ENTRY_POINTS", set())
    try:
        with pytest.raises(ImportError, match=message) as err:
            available_adapters()
        assert "oca_bench.baselines" in str(err.value) and entry_point in str(err.value)
    finally:
        sys.modules.pop("toy_six", None)


def test_a_config_without_its_adapter_is_a_usage_error(tmp_path):
    conf = write_plugin(tmp_path)  # not on sys.path: the entry point is not visible
    with options.searching([f"file://{conf}"]):
        with pytest.raises(UsageError, match="no adapter is registered"):
            options.load_option("baseline", "toy_six")


def _table_rows(markdown: str, label: str) -> list[list[str]]:
    rows = [line.strip("|").split("|") for line in markdown.splitlines() if line.startswith("| ")]
    return [[c.strip() for c in r] for r in rows if r[0].strip().startswith(label)]


def test_sixth_baseline_runs_end_to_end(plugin, tmp_path):
    """``python -m oca_bench`` (in this process) with the plugin on the path (``plugin``: as on
    PYTHONPATH) and its conf on the search path: the standard table has Toy-6 rows with our
    numbers and empty paper columns."""
    out = tmp_path / "out"
    args = [
        "+experiment=standard",
        "experiment.baselines=[matr,toy_six]",
        "experiment.variants=[base,ref,oca]",
        f"hydra.searchpath=[file://{plugin}]",
    ]
    start = time.monotonic()
    r = cli_inproc(args, out)
    assert r.returncode == 0, r.stderr[-3000:]
    assert time.monotonic() - start < 120

    client, [table_run] = runs_of(out, "standard", kind="table")
    note = table_run.data.tags["mlflow.note.content"]  # the glance, then the markdown
    md = "### " + note.split("\n### ", 1)[1]  # the markdown (the console prints it short)
    assert any(x.startswith("Toy-6+OCA ") for x in r.stdout.splitlines()), r.stdout
    rows = _table_rows(md, "Toy-6")
    assert [row[0] for row in rows] == ["Toy-6", "Toy-6+Ref", "Toy-6+OCA"], md
    number = re.compile(r"^\d\.\d{3}")
    for row in rows:
        assert row[1] == "ok" and number.match(row[3]), row  # IR: ours
        assert row[4] == "—", row  # IR: the paper printed no Toy-6 row
    # the table's regenerate command carries the search path it needs
    regen = next(line for line in md.splitlines() if line.startswith("Regenerate:"))
    assert "hydra.searchpath=" in regen, regen

    text = Path(
        client.download_artifacts(table_run.info.run_id, "tables/standard.csv", str(tmp_path))
    ).read_text()
    toy = [row for row in csv.DictReader(io.StringIO(text)) if row["baseline"] == "toy_six"]
    assert [row["variant"] for row in toy] == ["base", "ref", "oca"]
    for row in toy:
        assert row["status"] == "ok" and 0.0 <= float(row["IR"]) <= 1.0
        assert row["IR_paper"] == ""
    assert toy[-1]["method"] == "Toy-6+OCA" and toy[-1]["IR_gain"] != ""
