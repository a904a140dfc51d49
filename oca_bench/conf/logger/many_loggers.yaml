# logger=many_loggers: CSV and TensorBoard beside MLflow (lightning-hydra-template's list form);
# a user's own logger is one more entry NAME: {_target_: CLASS, ...its arguments} (a file of
# their logger/ in hydra.searchpath). Rule: changes no number, no key, no run name.
defaults:
  - csv
  - tensorboard
