"""The paper's experiments run in-process, and perception's accuracy against the simulator's ground
truth.

- `cli`: ``rlsteer experiment NAME``, arguments into `settings.Settings`, exit status.
- `run`: each experiment of §6, from its learning runs to its report (`run_experiment`).
- `training`: the learner table of each task, the closed loop of the two PCs without links, the
  training loop and one learning run.
- `evaluation`: greedy drives of a learned policy and the pure-pursuit baseline; issue 6's targets.
- `measures`: numbers measured on Q tables and records (learning speed, stability, exploration).
- `findings`: the paper's claims as verdicts, pure functions of those numbers.
- `report`: ``NAME.json``, ``NAME.md`` and the summary lines; `figures`: the PNGs; `progress`:
  the progress bar.
- `perception_accuracy`: perception's errors against the simulator's ground truth.
"""
