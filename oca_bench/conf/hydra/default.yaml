job:
  name: oca_bench
  chdir: false
  config:
    override_dirname:
      exclude_keys:
        - paths.outputs
        - experiment
        - +experiment
        - scale
run:
  dir: ${paths.outputs}/runs/${now:%Y-%m-%d_%H-%M-%S}
sweep:
  dir: ${paths.outputs}/multirun/${now:%Y-%m-%d_%H-%M-%S}
  subdir: ${hydra.job.num}
callbacks:
  # creates the MLflow store + the sweep's parent run before jobs start; builds tables at the end
  mlflow_parent:
    _target_: oca_bench.run.sweep.MultirunCallback
# `python -m oca_bench --help` (--hydra-help stays Hydra's own). The option lists are those of the
# config search path ($APP_CONFIG_GROUPS: conf/ plus any hydra.searchpath=[...] of the command
# line); the paths are this command's (`paths.outputs=DIR --help` shows DIR). Rule: the
# paragraphs below name every option of conf/experiment, conf/scale, conf/recipe and
# conf/debug (tests/test_help.py fails on a new option left out).
help:
  app_name: oca_bench
  header: |-
    oca_bench: regenerate, extend and stress-test the OCA paper's tables (ODE-driven
    cross-attention for image-to-point-cloud registration).

    Usage: python -m oca_bench experiment=NAME [scale=NAME] [recipe=NAME] [debug=NAME]
                               [key=value ...] [-m key=v1,v2 ...]
           (+experiment=NAME works too; without an experiment nothing runs)
  footer: |-
    Hydra: --cfg job (the composed config), --info defaults-tree, -m / --multirun (a sweep;
    ablation_* experiments sweep by themselves), --hydra-help (Hydra's own help).
    More: README.md; python -m oca_bench.tables --help.
  template: |-
    ${hydra.help.header}

    == Options (group=option) ==
    $APP_CONFIG_GROUPS
    experiment  one paper table each: standard (Table 1), fine_tuning (2-4), zero_shot (5),
                propagation_methods (6), ablation_T / _tau / _gamma / _omega (7-10, the paper's
                grids, multirun by themselves), runtime (11), ablation_design (Sec. 4.2's
                design choices), failure_textureless (Fig. 8), ablation (one Matr+OCA cell to
                sweep by hand)
    scale       sizes: smoke (tests; tiny models, 3 test pairs per cell), cpu (the default),
                cpu_real (cpu's sizes, every training pair for 4 epochs: real 7-Scenes-like
                images), paper (2D3D-MATR's 480x640, 30k points, 25 + 7 epochs)
    recipe      how a model learns and matches; each scale picks one (smoke: matr_usac,
                cpu: cpu_fast, cpu_real: cpu_real, paper: matr)
    debug       none (default); fdr: 1 batch of every stage and evaluation; limit: 3 batches per
                epoch, 3 test pairs; overfit: 20 epochs on the same 3 batches. Debug runs get
                their own stage keys: nothing they train is reused by a real run
    trainer     cpu (default), gpu, ddp; any lightning.Trainer argument passes through:
                trainer.max_epochs=2 (every stage), trainer.limit_train_batches=10, ...
    baseline, variant   chosen by the experiment (experiment.baselines=[matr,flow_i2p],
                experiment.variants=[base,oca]); baseline=NAME baseline.adapter.KEY=V tunes one

    == Examples ==
    python -m oca_bench experiment=zero_shot                  Table 5 at scale=cpu (~12 min, 2 cores)
    python -m oca_bench experiment=standard scale=smoke       Table 1 with tiny models
    python -m oca_bench experiment=standard debug=fdr experiment.baselines=[matr]   does it run?
    python -m oca_bench experiment=ablation -m oca.T=1,2,3,4,5 oca.tau=0.1      a sweep by hand
    python -m oca_bench experiment=fine_tuning trainer=gpu trainer.max_epochs=5
    python -m oca_bench experiment=zero_shot --cfg job        print the composed config
    python -m oca_bench.tables --experiment zero_shot         rebuild a table from MLflow alone

    == Outputs ==
    Everything goes under paths.outputs = ${paths.outputs}
      MLflow store  ${tracking.uri} (artifacts ${tracking.artifact_root})
      dashboard     make ui OUT=${paths.outputs}  ->  http://127.0.0.1:5000
      caches        ${paths.cache}/stages (trained stages), ${paths.cache}/evals; data ${paths.data}
      Hydra runs    ${paths.outputs}/runs, sweeps ${paths.outputs}/multirun

    ${hydra.help.footer}
