"""Analyses: linear models, poles and margins (:mod:`.linear`, plots in :mod:`.plots`),
random response (:mod:`.random_response`), ride comfort (:mod:`.comfort`), resonance
prediction (:mod:`.resonance`), post-processing of time histories (:mod:`.signals`), the
vehicle frozen on the flexible girder (:mod:`.coupled`, :mod:`.guideway_stability`), the
stability study over a guideway design space (:mod:`.stability_map`), the loop delay in the linear models (:mod:`.delay`) and the design-code checks of a run
(:mod:`.code_checks`)."""
