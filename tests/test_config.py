"""Every experiment config composes (Hydra compose API), and the CLI's guard rails work."""

import pytest
from e2e_utils import cli_inproc
from hydra import compose, initialize_config_dir
from hydra.core.global_hydra import GlobalHydra
from omegaconf import OmegaConf

from oca_bench import CONF_DIR, PAPER_DIR
from oca_bench.config.options import available
from oca_bench.run.experiment import Experiment

CONF = str(CONF_DIR)
EXPERIMENTS = [
    "standard",
    "fine_tuning",
    "zero_shot",
    "ablation",
    "ablation_T",
    "ablation_tau",
    "ablation_gamma",
    "ablation_omega",
    "runtime",
]


def _compose(overrides, hydra_cfg=False):
    GlobalHydra.instance().clear()
    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        return compose("config", overrides=overrides, return_hydra_config=hydra_cfg)


def test_all_experiments_present():
    assert set(EXPERIMENTS) <= set(available("experiment"))


@pytest.mark.parametrize("name", EXPERIMENTS)
@pytest.mark.parametrize("scale", ["smoke", "cpu", "paper"])
def test_experiment_composes_and_resolves(name, scale, tmp_path):
    cfg = _compose([f"+experiment={name}", f"scale={scale}", f"paths.outputs={tmp_path}"])
    OmegaConf.resolve(cfg)
    assert cfg.experiment.name == name
    assert cfg.scale.name == scale
    assert cfg.tracking.uri == f"sqlite:///{tmp_path}/mlflow.db"
    for t in cfg.experiment.targets:
        assert t == "source" or t in cfg.targets
    for b in cfg.experiment.baselines:
        assert (CONF_DIR / "baseline" / f"{b}.yaml").is_file()
    for v in cfg.experiment.variants:
        assert (CONF_DIR / "variant" / f"{v}.yaml").is_file()
    for table in cfg.experiment.tables:
        assert (PAPER_DIR / f"{table}.yaml").is_file()


def test_ablation_grids_are_multirun_with_the_papers_values():
    from oca_bench.report.paper import load_paper_table

    for p in ("T", "tau", "gamma", "omega"):
        cfg = _compose([f"+experiment=ablation_{p}"], hydra_cfg=True)
        assert str(cfg.hydra.mode) == "RunMode.MULTIRUN"
        grid = [float(v) for v in str(cfg.hydra.sweeper.params[f"oca.{p}"]).split(",")]
        assert grid == [float(v) for v in load_paper_table(f"ablation_{p}")["param"]["values"]]


def test_cells_and_stage_chains_share_the_pretraining(tmp_path):
    cfg = _compose(["+experiment=zero_shot", "scale=smoke", f"paths.outputs={tmp_path}"])
    exp = Experiment(cfg)
    assert len(exp.cells) == 4 * 3
    chains = {exp.plan.cell_name(c): exp.plan.chain(c) for c in exp.cells}
    ref, oca, zero = (chains[f"matr{s}@scannet"] for s in ("+ref", "+oca", "+zero-oca"))
    assert ref.key == zero.key  # Zero-OCA = the X+Ref chain, OCA only at test
    assert ref.key != oca.key
    assert ref.parent.key == oca.parent.key  # the shared tau = 0 pretraining
    assert ref.config["oca"] is None and oca.config["oca"]["tau"] == cfg.oca.tau
    # two-stage baselines start from Matr's own pretraining (one stage for all three)
    flow = chains["flow_i2p+oca@scannet"].chain()
    ldf = chains["ldf_i2p+ref@scannet"].chain()
    assert [s.kind for s in flow] == ["pretrain", "pretrain", "continue"]
    assert flow[0].key == ldf[0].key == ref.parent.key
    assert flow[0].config["baseline"] == "matr" and flow[1].config["baseline"] == "flow_i2p"
    e1 = cfg.scale.train.epochs_pretrain
    assert flow[1].config["train"]["epochs"] == max(1, -(-e1 // 2))
    # later stages resume the pretraining's step decay where it ended
    lr, decay = cfg.scale.train.lr, cfg.scale.train.lr_decay
    assert ref.parent.config["optim"]["lr"] == lr
    assert ref.config["optim"]["lr"] == pytest.approx(lr * decay**e1)
    assert flow[1].config["optim"]["lr"] == pytest.approx(lr * decay**e1)
    done = e1 + flow[1].config["train"]["epochs"]
    assert flow[2].config["optim"]["lr"] == pytest.approx(lr * decay**done)
    bridge = chains["bridge+ref@scannet"].chain()
    assert [s.kind for s in bridge] == ["pretrain", "continue"]
    n_stages = len({s.key for c in chains.values() for s in c.chain()})
    assert n_stages == 2 + 2 + 2 * 4  # matr, bridge, flow, ldf stage 2; 8 continues


def test_start_from_matr_turns_one_stage_baselines_into_second_stages(tmp_path):
    """recipe=cpu_fast (scale=cpu's default) lists Bridge and CA-I2P in
    scale.train.start_from_matr: they load Matr's pretraining and train as a second stage;
    with recipe=matr (scale=paper's default, or scale=cpu recipe=matr) they train from scratch."""
    over = ["+experiment=standard", f"paths.outputs={tmp_path}"]
    cpu = Experiment(_compose(over))
    t = cpu.scale["train"]
    assert set(t["start_from_matr"]) == {"bridge", "ca_i2p"}
    matr_key = cpu.plan.chain(next(c for c in cpu.cells if c.baseline == "matr")).key
    for b in ("bridge", "ca_i2p"):
        cell = next(c for c in cpu.cells if c.baseline == b and c.variant == "base")
        first, second = cpu.plan.chain(cell).chain()
        assert first.key == matr_key and first.config["baseline"] == "matr"
        assert second.config["baseline"] == b and second.kind == "pretrain"
        assert second.config["train"]["epochs"] == max(1, -(-t["epochs_pretrain"] // 2))
        assert second.config["train"]["max_pairs"] == t["max_second_stage_pairs"]
        lr = t["lr"] * t["lr_decay"] ** t["epochs_pretrain"]
        assert second.config["optim"]["lr"] == pytest.approx(lr)
    for scratch in (["scale=paper"], ["scale=cpu", "recipe=matr"]):
        exp = Experiment(_compose([*over, *scratch]))
        cell = next(c for c in exp.cells if c.baseline == "bridge" and c.variant == "base")
        assert [s.config["baseline"] for s in exp.plan.chain(cell).chain()] == ["bridge"]
    with pytest.raises(ValueError, match="start_from_matr: 'nope'"):
        Experiment(_compose([*over, "scale.train.start_from_matr=[bridge,nope]"]))


def test_stage_and_eval_keys_follow_the_synthetic_generator(tmp_path, monkeypatch):
    """Another generator version or domain definition gives other data, so other keys: cached
    stages and finished evaluations of the old data are not reused."""
    from dataclasses import replace

    from oca_bench.data.synthetic import generator
    from oca_bench.data.synthetic.domains import DOMAINS
    from oca_bench.util.keys import content_key

    exp = Experiment(_compose(["+experiment=standard", "scale=smoke", f"paths.outputs={tmp_path}"]))
    cell = exp.cells[0]

    def keys():
        last = exp.plan.chain(cell)
        return last.key, content_key(exp.plan.eval_identity(cell, last))

    before = keys()
    assert keys() == before
    dom = DOMAINS["seven_scenes_like"]
    monkeypatch.setitem(DOMAINS, "seven_scenes_like", replace(dom, motion_scale=0.5))
    moved = keys()
    assert moved[0] != before[0] and moved[1] != before[1]
    monkeypatch.setattr(generator, "GENERATOR_VERSION", generator.GENERATOR_VERSION + 1)
    bumped = keys()
    assert bumped[0] not in (before[0], moved[0]) and bumped[1] not in (before[1], moved[1])


def test_continue_and_second_stages_have_their_own_pair_caps(tmp_path):
    over = ["+experiment=zero_shot", "scale=smoke", f"paths.outputs={tmp_path}"]
    exp = Experiment(_compose([*over, "scale.train.max_continue_pairs=7"]))
    cell = next(c for c in exp.cells if c.baseline == "bridge" and c.variant == "oca")
    cont = exp.plan.chain(cell)
    assert cont.kind == "continue" and cont.config["train"]["max_pairs"] == 7
    assert cont.parent.config["train"]["max_pairs"] == exp.scale["train"]["max_train_pairs"]
    exp = Experiment(_compose([*over, "scale.train.max_second_stage_pairs=5"]))
    cell = next(c for c in exp.cells if c.baseline == "flow_i2p" and c.variant == "ref")
    second, first = exp.plan.chain(cell).parent, exp.plan.chain(cell).parent.parent
    assert second.config["train"]["max_pairs"] == 5 and first.config["baseline"] == "matr"
    assert first.config["train"]["max_pairs"] == exp.scale["train"]["max_train_pairs"]
    cell = next(c for c in exp.cells if c.baseline == "bridge" and c.variant == "oca")
    plain = Experiment(_compose(over))  # smoke's caps are ${.max_train_pairs}: the training cap
    assert (
        plain.plan.chain(cell).config["train"]["max_pairs"]
        == plain.scale["train"]["max_train_pairs"]
    )


def test_fine_tuning_chain_appends_a_target_stage(tmp_path):
    cfg = _compose(["+experiment=fine_tuning", "scale=smoke", f"paths.outputs={tmp_path}"])
    exp = Experiment(cfg)
    cell = next(
        c for c in exp.cells if c.baseline == "matr" and c.variant == "oca" and c.target == "tum"
    )
    chain = exp.plan.chain(cell).chain()
    assert [s.kind for s in chain] == ["pretrain", "continue", "finetune"]
    assert chain[-1].config["data"]["split"] == "finetune"
    assert chain[-1].config["data"]["data"]["format"] == "tum"
    t = cfg.scale.train
    done = t.epochs_pretrain + t.epochs_continue
    lr = t.lr * t.lr_decay**done
    assert chain[-1].config["optim"]["lr"] == pytest.approx(lr)


def test_cli_without_or_with_unknown_experiment_exits_clearly(tmp_path):
    r = cli_inproc([], tmp_path, fast=False)
    assert r.returncode == 2 and "no experiment given" in r.stderr and "zero_shot" in r.stderr
    r = cli_inproc(["+experiment=zeroshot"], tmp_path, fast=False)
    assert r.returncode == 2 and "unknown experiment 'zeroshot'" in r.stderr


def test_cli_prints_the_config():
    r = cli_inproc(["+experiment=zero_shot", "--cfg", "job"], None, fast=False)
    assert r.returncode == 0, r.stderr
    assert "name: zero_shot" in r.stdout and "scannet_like" in r.stdout


# ---------------------------------------------------------------------------- scales and recipes

# A scale (conf/scale/) sets sizes; a recipe (conf/recipe/) sets how a model learns and matches,
# in these keys of the composed config (and nowhere else). A recipe sets all of RECIPE_KEYS;
# scale.model.loss.fine_patches only where its fine loss is not MATR's (absent = MATR's).
RECIPE_KEYS = {
    "recipe",
    "scale.train.lr",
    "scale.train.lr_decay",
    "scale.train.weight_decay",
    "scale.train.start_from_matr",
    "scale.model.grayscale",
    "scale.model.loss.coarse.matr_overlap_bug",
    "scale.model.loss.fine.max_correspondences",
    "scale.eval.coarse_topk",
    "scale.eval.coarse_threshold",
    "scale.eval.num_correspondences",
    "scale.eval.fine_topk",
    "scale.eval.fine_threshold",
    "scale.eval.pnp_method",
    "scale.eval.pnp_refine",
}
OPTIONAL_RECIPE_PREFIX = "scale.model.loss.fine_patches"
DEFAULT_RECIPE = {"smoke": "matr_usac", "cpu": "cpu_fast", "cpu_real": "cpu_real", "paper": "matr"}
SCALES = sorted(DEFAULT_RECIPE)


def _flat(d, prefix=""):
    """{dotted key: leaf} of a nested dict (lists are leaves)."""
    out = {}
    for k, v in d.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        out.update(_flat(v, key) if isinstance(v, dict) else {key: v})
    return out


def _is_recipe_key(key: str) -> bool:
    return key in RECIPE_KEYS or key.startswith(OPTIONAL_RECIPE_PREFIX)


def _composed(scale: str, recipe: str | None = None) -> dict:
    """The flattened, resolved config of ``scale=<scale> [recipe=<recipe>]``."""
    over = ["+experiment=standard", f"scale={scale}", *([f"recipe={recipe}"] if recipe else [])]
    return _flat(OmegaConf.to_container(_compose(over), resolve=True))


def test_every_scale_selects_its_default_recipe():
    assert set(available("recipe")) == {"cpu_fast", "cpu_real", "matr", "matr_usac"}
    for scale, recipe in DEFAULT_RECIPE.items():
        cfg = _compose(["+experiment=standard", f"scale={scale}"], hydra_cfg=True)
        assert cfg.recipe == recipe and cfg.hydra.runtime.choices.recipe == recipe
        assert cfg.source.scenes == cfg.scale.data.synthetic_scenes  # plain interpolations
    assert _compose(["+experiment=standard"]).recipe == "cpu_fast"  # scale=cpu, the default


def test_the_recipes_pin_their_published_or_chosen_values():
    matr = {
        "scale.train.lr": 1e-4,  # 2D3D-MATR: Adam, lr 1e-4, x0.95 per epoch, weight decay 1e-6
        "scale.train.lr_decay": 0.95,
        "scale.train.weight_decay": 1e-6,
        "scale.train.start_from_matr": [],  # one-stage baselines from scratch, as published
        "scale.model.loss.fine.max_correspondences": 256,
        "scale.eval.coarse_topk": 3,
        "scale.eval.coarse_threshold": 0.75,
        "scale.eval.num_correspondences": 96,
        "scale.eval.fine_topk": 1,
        "scale.eval.fine_threshold": 0.75,
        "scale.eval.pnp_method": "ransac",
        "scale.eval.pnp_refine": False,
    }
    cpu_fast = {
        **matr,
        "scale.train.lr": 6e-4,
        "scale.train.lr_decay": 0.3,
        "scale.train.start_from_matr": ["bridge", "ca_i2p"],
        "scale.eval.num_correspondences": 256,
        "scale.eval.fine_threshold": 0.6,
        "scale.eval.pnp_method": "usac",
        "scale.eval.pnp_refine": True,
        "scale.model.loss.fine_patches.kind": "infonce",
        "scale.model.loss.fine_patches.max_patches": 128,
        "scale.model.loss.fine_patches.temperature": 0.05,
    }
    usac = {**matr, "scale.eval.pnp_method": "usac", "scale.eval.pnp_refine": True}
    cpu_real = {**cpu_fast, "scale.train.lr": 1.2e-3, "scale.train.lr_decay": 0.6}
    recipes = (("matr", matr), ("cpu_fast", cpu_fast), ("matr_usac", usac), ("cpu_real", cpu_real))
    for recipe, want in recipes:
        got = _composed("smoke", recipe)
        assert {k: got[k] for k in want} == want
        assert got["recipe"] == recipe
        has_patches = any(k.startswith(OPTIONAL_RECIPE_PREFIX) for k in got)
        assert has_patches == recipe.startswith("cpu_")  # absent: MATR's fine loss


def test_scale_files_hold_no_recipe_key_and_recipes_set_every_one():
    for scale in SCALES:
        raw = OmegaConf.to_container(OmegaConf.load(CONF_DIR / "scale" / f"{scale}.yaml"))
        raw.pop("defaults")
        keys = {f"scale.{k}" for k in _flat(raw)}
        assert not {k for k in keys if _is_recipe_key(k)}, scale
    for recipe in available("recipe"):
        got = _composed("smoke", recipe)
        assert RECIPE_KEYS <= set(got), recipe


@pytest.mark.parametrize("scale", SCALES)
def test_recipe_swaps_only_the_recipe_keys(scale):
    """scale=S recipe=R: the sizes of S, the recipe values of R (the same at every scale)."""
    default = _composed(scale)
    for recipe in available("recipe"):
        got = _composed(scale, recipe)
        sizes = {k: v for k, v in got.items() if not _is_recipe_key(k)}
        assert sizes == {k: v for k, v in default.items() if not _is_recipe_key(k)}
        other = _composed(next(s for s in SCALES if s != scale), recipe)
        assert {k: v for k, v in got.items() if _is_recipe_key(k)} == {
            k: v for k, v in other.items() if _is_recipe_key(k)
        }


def test_no_oc_select_fallback_in_the_configs():
    """A fallback would hide a missing key behind a value that agrees with no scale."""
    files = sorted(CONF_DIR.rglob("*.yaml"))
    assert len(files) > 20
    for f in files:
        assert "oc.select" not in f.read_text(), f


@pytest.mark.parametrize(
    "scale, recipe, lr, fine_threshold",
    [("cpu", "matr", "0.0001", "0.75"), ("paper", "cpu_fast", "0.0006", "0.6")],
)
def test_cli_overrides_the_scales_recipe(scale, recipe, lr, fine_threshold):
    args = ["+experiment=standard", f"scale={scale}", f"recipe={recipe}", "--cfg", "job"]
    r = cli_inproc(args, None, fast=False)
    assert r.returncode == 0, r.stderr
    assert f"recipe: {recipe}\n" in r.stdout and f"  name: {scale}\n" in r.stdout
    assert f"    lr: {lr}\n" in r.stdout and f"    fine_threshold: {fine_threshold}\n" in r.stdout


@pytest.mark.parametrize("scale", ["smoke", "cpu", "paper"])
@pytest.mark.parametrize("recipe", ["matr", "cpu_fast", "matr_usac"])
def test_every_model_and_loss_argument_is_in_the_config(scale, recipe):
    """No value falls back to a literal in code: each argument of the skeleton and of the
    losses it builds is a key of the composed scale (wiring and test-time keys aside)."""
    import inspect

    from oca_bench.models import losses
    from oca_bench.models.skeleton import I2PSkeleton
    from oca_bench.run.runtime import EVAL_MODEL_KEYS

    def args(fn, drop=()):
        return set(inspect.signature(fn).parameters) - {"self", "kwargs", *drop}

    with initialize_config_dir(config_dir=CONF, version_base="1.3"):
        cfg = compose("config", overrides=[f"scale={scale}", f"recipe={recipe}"])
    sc = OmegaConf.to_container(cfg.scale, resolve=True)
    model, loss = sc["model"], sc["model"]["loss"]
    wiring = ("adapter", "adapter_kwargs", "oca")
    assert args(I2PSkeleton.__init__, wiring) - set(EVAL_MODEL_KEYS) <= set(model)
    assert set(EVAL_MODEL_KEYS) <= set(sc["eval"])
    assert args(losses.MatrLoss.__init__, ("fine_patches",)) <= set(loss)
    assert args(losses.CoarseCircleLoss.__init__) <= set(loss["coarse"])
    assert args(losses.FineCircleLoss.__init__) <= set(loss["fine"])
    if loss.get("fine_patches"):
        radii = {k for k in loss["fine"] if k.endswith(("_3d", "_2d"))}  # shared with fine
        assert args(losses.FinePatchLoss.__init__) <= set(loss["fine_patches"]) | radii
