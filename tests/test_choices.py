"""The config's choice lists: each defined once, at its owner, and the validation models read
them (oca_bench.config.schema, oca_bench.report.paper)."""

import ast
import typing
from pathlib import Path

import yaml
from omegaconf import OmegaConf

import oca_bench
from oca_bench import CONF_DIR, PAPER_DIR
from oca_bench.config import schema as S
from oca_bench.config.options import available
from oca_bench.data import names
from oca_bench.oca.settings import FORMS, PRUNES
from oca_bench.report.paper import EXPERIMENTS, PaperTableModel

PACKAGE = Path(oca_bench.__file__).parent

# the config groups whose options the models read, and the field that reads each
GROUP_FIELDS = {
    "baseline": (S.ExperimentModel, "baselines"),
    "variant": (S.ExperimentModel, "variants"),
    "recipe": (S.ConfigModel, "recipe"),
}
# the groups Hydra itself selects from (an unknown option is its composition error) or that
# name what to run (no_experiment_message lists them)
HYDRA_SELECTED = {"data", "debug", "experiment", "hydra", "oca", "paths", "scale", "tracking"}
HYDRA_SELECTED |= {"trainer"}
# lightning-hydra-template's groups (issue 29.7): extra loggers, searches, this machine's settings
HYDRA_SELECTED |= {"logger", "hparams_search", "local"}


def _choices(model, name: str) -> list:
    """The choices a field accepts (of its items, for a list field)."""
    fi = model.model_fields[name]
    ann = S._annotated(fi)
    inner = S._unwrap(ann)
    if typing.get_origin(inner) is list:
        ann = typing.get_args(inner)[0]
    return S.choices_of(ann, {})


def _yaml(path: Path) -> dict:
    return OmegaConf.to_container(OmegaConf.load(path), resolve=True)


def test_every_config_group_is_read_from_its_option_files():
    groups = {p.name for p in CONF_DIR.iterdir() if p.is_dir()}
    assert groups == set(GROUP_FIELDS) | HYDRA_SELECTED, "classify the new config group"
    for group, (model, field) in GROUP_FIELDS.items():
        files = sorted(p.stem for p in (CONF_DIR / group).glob("*.yaml"))
        assert _choices(model, field) == available(group) == files, group
    assert set(S.CONFIG_GROUPS) == set(GROUP_FIELDS)


def test_oca_forms_are_the_layers():
    assert _choices(S.OcaModel, "form") == list(FORMS)
    assert _choices(S.OcaModel, "prune") == list(PRUNES)
    forms = [_yaml(p).get("oca", {}).get("form") for p in (CONF_DIR / "variant").glob("*.yaml")]
    assert [f for f in forms if f is not None], "no variant sets oca.form"
    assert {f for f in forms if f is not None} <= set(FORMS)
    assert _yaml(CONF_DIR / "oca" / "default.yaml")["form"] in FORMS


def test_protocols_are_the_one_list():
    assert _choices(S.ExperimentModel, "protocol") == list(S.PROTOCOLS)
    assert _choices(PaperTableModel, "protocol") == list(S.PROTOCOLS)
    used = set()
    for p in (CONF_DIR / "experiment").glob("*.yaml"):
        protocol = (yaml.safe_load(p.read_text()).get("experiment") or {}).get("protocol")
        assert protocol is None or protocol in S.PROTOCOLS, p  # None: from its defaults
        used.add(protocol)
    assert used - {None} == set(S.PROTOCOLS)
    for p in PAPER_DIR.glob("*.yaml"):
        assert yaml.safe_load(p.read_text())["protocol"] in S.PROTOCOLS, p
    assert {p.stem for p in (CONF_DIR / "experiment").glob("*.yaml")} >= set(EXPERIMENTS)


def test_data_configs_use_the_names_lists():
    assert _choices(S.DataModel, "format") == list(names.DATA_FORMATS)
    assert _choices(S.DataModel, "dataset") == list(names.DATASETS)
    assert _choices(S.DataModel, "split_protocol") == list(names.SPLIT_PROTOCOLS)
    for p in (CONF_DIR / "data").glob("*.yaml"):
        data = yaml.safe_load(p.read_text())
        assert data["format"] in names.DATA_FORMATS, p
        dataset = data["format"] if data["dataset"] == "${.format}" else data["dataset"]
        assert dataset in names.DATASETS, p
        assert data["split_protocol"] in names.SPLIT_PROTOCOLS, p


def _string_tuples() -> list[tuple[str, tuple]]:
    """Every tuple / list literal of strings in the package's modules, with its file."""
    found = []
    for path in PACKAGE.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Tuple | ast.List) and node.elts:
                if all(isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
                    found.append(
                        (str(path.relative_to(PACKAGE)), tuple(e.value for e in node.elts))
                    )
    return found


def test_no_choice_list_is_written_twice():
    literals = _string_tuples()
    lists = {
        "FORMS": FORMS,
        "PRUNES": PRUNES,
        "PROTOCOLS": S.PROTOCOLS,
        "SPLIT_PROTOCOLS": names.SPLIT_PROTOCOLS,
        "EXPERIMENTS": EXPERIMENTS,
        "ACCELERATORS": S.ACCELERATORS,
    }
    for name, choices in lists.items():
        where = [path for path, t in literals if t == tuple(choices)]
        assert len(where) == 1, (name, where)
    assert [p for p, t in literals if t == ("paper", "reference", "simple_ddpm", "simple_fm")] == [
        "oca/settings.py"
    ]
