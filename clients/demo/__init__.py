"""The end-to-end demo (``promplan demo``): the main job on the embedded default.

:mod:`.scenario` builds the task (demonstrations on the shipped 7-DoF arm, the new goal,
the obstacle, the rollout cost), :mod:`.pipeline` runs it as a client of an in-process
server, :mod:`.pictures` draws the figures.
"""
