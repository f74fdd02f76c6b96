"""The coupled vehicle-guideway time simulation: pre-run checks and the run plan
(:mod:`.plan`, :mod:`.prerun`), the time line with its support crossings
(:mod:`.timeline`), the irregularity inputs (:mod:`.inputs`), girder outputs
(:mod:`.girder_output`), the CasADi kernel and the ground map (:mod:`.kernel`) compiled
through a verified cache (:mod:`.codegen`), the ground map's half-modal evaluation
(:mod:`.ground_map`), one BLAS thread for a run's small products (:mod:`.blas`), the girder
windows of the coupled segments (:mod:`.window`), the fixed-step run loop (:mod:`.run_loop`),
parked runs (:mod:`.standstill`), the result assembler (:mod:`.assemble`), the run
(:mod:`.simulate`), the adaptive CVODES reference path (:mod:`.cvodes`) with its smooth
spline irregularity inputs (:mod:`.smooth_inputs`), results
(:mod:`.results`), the registry of channels and summaries with their units
(:mod:`.channels`), result files (:mod:`.output`, written atomically by :mod:`.atomic`)
and speed sweeps (:mod:`.sweep`)."""
