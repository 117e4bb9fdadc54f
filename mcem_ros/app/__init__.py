"""``mcem run``: the run folder (:mod:`.runfolder`), starting the nodes composed in one process
or one process each (:mod:`.launch`), progress, stats, curve, resume (:mod:`.run`).

Belongs here: what a user runs. It may import every layer below; nothing below imports it."""
