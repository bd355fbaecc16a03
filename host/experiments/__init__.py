"""The paper's experiments and the rest bench, run against SITL."""
