"""The paper's experiments run in-process: the command line, training, findings, reports and
figures, and perception's accuracy against the simulator's ground truth."""
