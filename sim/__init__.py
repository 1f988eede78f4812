"""What a run is: scenarios, the world and its timeline, criteria and metrics, the verdict and result, the firmware table and
run layer, the SIL and replay runners, and the batch engine (sim.batch) that runs N members in C."""
