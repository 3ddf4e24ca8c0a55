"""harvestd: the daemon of a 3-DOF vacuum-tube apple-harvesting robot."""
