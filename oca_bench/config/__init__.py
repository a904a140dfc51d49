"""Configuration at the edges: which config options exist (``options``), what a composed config
may hold (``schema``), the usage errors a command line gets before Hydra starts (``preflight``)
and which Lightning Trainer arguments a config may set (``trainer``). Nothing here trains,
evaluates or logs; library code elsewhere takes plain arguments."""
