# The simulated robot with its camera fixed (no pan/tilt head), its looks
# executed by turning the base (services/body_head): `qnav run SCENARIO
# --params deploy/params/fixed_camera.yaml`, `qnav experiment ... --params ...`.
base:
  pan_limit_deg: 1.0e-6    # the head cannot pan ...
  tilt_limit_deg: 1.0e-6   # ... nor tilt
body_head: {}              # start the body-as-head executor, with its defaults
