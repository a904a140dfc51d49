"""Running an experiment: the coordinator (``experiment``) turns a composed config into cells
and their stage chains (``chain``), trains each stage once per stage key (``stages``,
``stage_cache``, ``callbacks``), evaluates each cell once per evaluation key (``evaluation``,
``eval_cache``), builds the model a stage config names (``runtime``), reads the data roles
(``data_roles``), and records what a parent run or a sweep did (``run_info``, ``sweep``).
``checkpoints`` loads a trained stage back; ``code_identity`` is the code digest in every key."""
