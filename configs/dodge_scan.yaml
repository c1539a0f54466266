# The certified filter with the dodge we recommend among moving bodies, from each robot's own scans:
# nothing privileged (docs/safety.md, "Every return from the robot's own scans", "Dodging into the walls",
# "Holding the dodge on"). An overlay: lay it over a run's config or a training config,
#   python -m jaxform.evaluate RUN --protocol more_obstacles --overlay configs/dodge_scan.yaml
#   python -m jaxform.train --config configs/paper_stage2.yaml --overlay configs/dodge_scan.yaml
# On 3 trained seeds it leaves 0.5% of the trials among 3-4 dynamic obstacles hit, for ~3 points of success.
filter:
  mode: certified
  prediction: scan          # velocities from the robot's last k scans (tracker.py)
  track_steps: 10           # k: over 1 s
  dodge_rays: true          # every moving return, not only the nearest obstacle point
  dodge_steps: 30           # each candidate held 3 s
  dodge_box: true           # no dodge out of the state box, where the bound pins a robot to the wall
  dodge_turns: [5, 10, 15, 20]  # turn in place first, then drive away
  dodge_hold: 5             # keep dodging for 0.5 s after a triggered dodge
