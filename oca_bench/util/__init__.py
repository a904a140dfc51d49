"""Small pieces every layer uses: atomic writes (``atomic``), SIGTERM as an interrupt
(``interrupts``), seeds and deterministic kernels (``determinism``) and content hashing
(``keys``)."""
