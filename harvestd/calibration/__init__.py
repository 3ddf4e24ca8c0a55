"""Calibrating the camera from the end-effector's marker: the poses to visit (``poses``), the
least-squares solution of the camera's extrinsics and the marker's offset (``solve``), the sweep
that moves the arm and gathers the observations (``sweep``), and the result file (``result``)."""
