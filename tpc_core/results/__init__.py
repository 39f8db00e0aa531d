"""Results regenerated from the checkpoints' training cards: many-episode evaluation (:mod:`.evaluation`), the
checkpoint table (:mod:`.table`), the paper's claims (:mod:`.claims`), learning curves (:mod:`.curves`), and the
rewriting of generated markdown blocks (:mod:`.blocks`). Each module's ``main`` is a command line
(``python scripts/<name>.py`` or ``python -m tpc_core.results.<module>``)."""
