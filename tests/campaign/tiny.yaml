# A tiny simulated robot for the campaign tests: a small camera image and three apples, so a
# one-pick run takes about a second.
camera:
  intrinsics: {width_px: 320, height_px: 180, fx_px: 227.5, fy_px: 227.5, cx_px: 160.0, cy_px: 90.0}
perception:
  detector: colour
sim:
  scene:
    apples: 3
