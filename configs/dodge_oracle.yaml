# As configs/dodge_scan.yaml, with the velocities of the moving bodies taken from the simulator (the
# paper's "oracle model", beyond its filter; privileged). On 3 trained seeds it leaves 0.1% of the
# trials among 3-4 dynamic obstacles hit, for 2 points of success (docs/safety.md, "Holding the dodge on").
filter:
  mode: certified
  prediction: oracle
  dodge_rays: true
  dodge_steps: 30
  dodge_box: true
  dodge_turns: [5, 10, 15, 20]
  dodge_hold: 5
