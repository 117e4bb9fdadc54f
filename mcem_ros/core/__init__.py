"""The shared vocabulary of every layer: episode and spec types (:mod:`.episode`), argument
checks (:mod:`.checks`), the per-episode random streams (:mod:`.seeding`), run identity
(:mod:`.runscope`) and config files read without ROS (:mod:`.config`).

Belongs here: small, dependency-free definitions used by several layers. It imports only
numpy and PyYAML, nothing of mcem_ros outside this folder."""
