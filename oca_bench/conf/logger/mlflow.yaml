# logger=mlflow (the default): each train run logs to its MLflow run and to nothing else. MLflow
# is always on (the tables read it); logger=csv | tensorboard | many_loggers add Lightning
# loggers beside it (conf/logger/). Rule: a logger records what trains; it changes no number,
# no stage or evaluation key and no run name.
