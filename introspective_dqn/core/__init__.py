"""The paper's concepts, in torch: the experience queue and FILTER (Alg. 2), the Monte Carlo
returns (eq. 3), the similarity g (eq. 1), the potentials (eqs. 2 and 4), the shaping reward F
and the episode recorder (Alg. 1), the demonstrations that seed the queue (§3.3), and the
counter-based random numbers.  Nothing here imports from the rest of the package."""
