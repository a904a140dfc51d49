"""The adapter registry is the one source of a baseline's name, label, schedule and note; a
baseline YAML holds its adapter's keyword arguments only."""

from __future__ import annotations

import inspect

import pytest
import yaml

from oca_bench import CONF_DIR
from oca_bench.config.options import available
from oca_bench.models.baselines import BaselineAdapter, adapter_class, available_adapters
from oca_bench.models.baselines.base import check_adapter_class, register_adapter
from oca_bench.report import paper

PAPER_ORDER = ("matr", "flow_i2p", "bridge", "ca_i2p", "ldf_i2p")
COMPARED = ("diff_reg",)  # Table 6's Diff-Reg: a compared method, after the paper's five
YAMLS = sorted((CONF_DIR / "baseline").glob("*.yaml"))


def test_the_package_registers_the_five_paper_baselines():
    assert available_adapters() == sorted(PAPER_ORDER + COMPARED)
    assert paper.BASELINES == PAPER_ORDER + COMPARED
    assert list(paper.BASELINE_LABELS) == list(PAPER_ORDER + COMPARED)
    assert paper.BASELINE_LABELS["ldf_i2p"] == "LDF-I2P (proxy)"


@pytest.mark.parametrize("path", YAMLS, ids=lambda p: p.stem)
def test_baseline_yaml_is_name_and_adapter_kwargs_only(path):
    content = yaml.safe_load(path.read_text())
    assert set(content) == {"name", "adapter"}, "label / schedule / note live on the class"
    assert content["name"] == path.stem
    cls = adapter_class(path.stem)
    assert cls.name == path.stem
    # every kwarg is one the adapter's constructor takes
    params = inspect.signature(cls.__init__).parameters
    assert set(content["adapter"] or {}) <= set(params), sorted(
        set(content["adapter"]) - set(params)
    )


def test_every_registered_adapter_has_a_config():
    assert set(available("baseline")) == set(available_adapters())


def test_class_attributes_are_the_labels_schedules_and_notes():
    got = {n: (adapter_class(n).label, adapter_class(n).schedule) for n in PAPER_ORDER}
    assert got == {
        "matr": ("Matr", "one_stage"),
        "flow_i2p": ("Flow-I2P", "two_stage"),
        "bridge": ("Bridge", "one_stage"),
        "ca_i2p": ("CA-I2P", "one_stage"),
        "ldf_i2p": ("LDF-I2P (proxy)", "two_stage"),
    }
    assert [n for n in PAPER_ORDER if adapter_class(n).note] == ["ldf_i2p"]
    assert "proxy" in adapter_class("ldf_i2p").note


@pytest.mark.parametrize(
    "attrs, message",
    [
        ({"name": "Bad-Name"}, "lower-case identifier"),
        ({"name": "reg_bad_label", "label": ""}, "label"),
        ({"name": "reg_bad_schedule", "schedule": "three_stage"}, "schedule"),
        ({"name": "reg_bad_note", "note": "  "}, "note"),
    ],
)
def test_registration_checks_the_class_attributes(attrs, message):
    cls = type("Bad", (BaselineAdapter,), dict(attrs))
    with pytest.raises(ValueError, match=message):
        check_adapter_class(cls)
    with pytest.raises(ValueError, match=message):
        register_adapter(cls)


def test_a_second_class_cannot_take_a_registered_name():
    imposter = type("Imposter", (BaselineAdapter,), {"name": "matr", "label": "Not Matr"})
    with pytest.raises(ValueError, match="registered twice"):
        register_adapter(imposter)
    assert adapter_class("matr").label == "Matr"
