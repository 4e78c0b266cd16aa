"""The paper's study (Section VI, Table 4, Figs. 3 and 5-8) on one flight, one command away.

`python -m study (--flight LOG | --sitl SCENARIO) --out DIR` runs:
1. the nominal and gPC H-infinity syntheses (or re-derives them from given gain files);
2. onboard's own front end (onboard.estimator.Estimator: stream alignment, segments, trim
   referencing) on the flight's MAVLink records, recording every filter perturbation
   (du, dy) it feeds the filter step; the study works on the longest valid straight segment
   (the paper's "results data segment", Fig. 4), where the perturbations are in one track frame;
3. the Monte Carlo of the nominal filter over xi (Eq. 55) on a process pool with a progress bar,
   and the gPC analysis of the same filter (one Galerkin run) as a cross-check;
4. one run of each gPC filter (formulations blockwise, exact, eps: Table 4 under each) with
   onboard's filter step (onboard.filter.WindFilter), which reports its own mean and variance
   (Eq. 30-31);
5. both filters replayed over the whole flight through onboard and, where the flight is
   simulated, scored against the truth (mean-wind RMS error, sitl.score);
and writes DIR/report.md, DIR/report.json and the figures (study.figures).

What is uncertain: A entries (the paper's 7,7 9,7 11,7 by default, or any of Table 3's 14) or
physical coefficients of Table 5 (`uncertain_params`: each moves every A and B entry it enters,
correlated entries). Large designs (14 entries at p = 2: 1 800 states) need the structured
Riccati solver (`solver="structured"`, blockwise only).

Past one machine: with `scheduler` (a Dask distributed address, or "local" for a LocalCluster
on the loopback) the Monte Carlo chunks and the truth-check flights run on Dask workers. The
draws, the chunks and the order of every sum are fixed before anything is submitted, so the
result is the same bit for bit as on the local process pool or in one process.

The package sits above the three it drives: it may import sitl, offline_synth and onboard; none
of them imports it. Modules: config (StudyConfig), synthesis (the filters), flight and segments
(the flight through onboard's front end), montecarlo (Eq. 55 over xi), metrics (Table 4, the
error against truth), truth (the truth check), executors (process pool, Dask), figures,
report (report.json, report.md), run (the steps in order), cli (`python -m study`).

Variances are those of the track-frame wind components (x along the segment, z down). On a
north-south segment (heading within 10 deg of 0 or 180, as in the paper and sitl's `passes`)
these are the variances of w_N, w_E, w_D up to sin^2 of the heading offset (a sign flip does not
change a variance; 10 deg mixes 3 % of one into the other), and the tables say w_N, w_E, w_D;
otherwise they say w_x, w_y, w_z.

The top package: it drives sitl, offline_synth and onboard, and none of them imports it
(ARCHITECTURE.md, "The study").
"""
