"""The System-PC's eye (paper §4, Fig. 1 left): image → scan rows → road marks → lane model →
ACSD. `pipeline.Perception` runs the stages in order; each stage is a module of its own."""
