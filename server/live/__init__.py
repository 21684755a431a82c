"""The live cell: the workcell in its own process (``sim_loop``), its parent side
(``sim_process``), the wire between them (``protocol``), the viser view and the teach panel."""
