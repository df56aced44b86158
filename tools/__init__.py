"""Developer tools: A/B timing of a change against an earlier revision, numba's compile
time, where a batched step's time goes. They print to the terminal; see tools/README.md."""
