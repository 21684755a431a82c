"""A task as data: key poses taught in the board frame (``task_spec``, built-ins in ``tasks/``),
teaching them by demonstration, and scene-variation files (``scene_file``, ``scenes/``)."""
