# The Lyapunov gains k1 = k2 (eq. 8) on the default robot: 4 gains x 3 seeds x 10 picks.
picks: 10
seeds: [1, 2, 3]
axes:
  gain:
    fields: [control.k1_per_s, control.k2_per_s]
    values: [2, 4, 8, 16]
