"""Pure control math: kinematics, reference trajectories, velocity laws, the prismatic PI, and
the timed loop that runs them. Nothing here knows about devices or the state machine."""
