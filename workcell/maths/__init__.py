"""Pure maths of the cell, no simulator: SE(3) poses, the arm's kinematics, wrench frames."""
