"""`objdepth demo`: a workflow built on the library, not library code.

- `pipeline`: the steps (synthetic drives -> ObjectNet pretraining -> training of `full` and `baseline` ->
  offline inference -> evaluation -> live replay -> viz), reuse of finished steps, the run;
- `replay`: the live replay of a test drive through the ROS 2 node, and its comparison with offline inference;
- `report`: OUT/report/report.md and report.html (tables, scale curve, figures, commands, timings).
"""
