"""Guideways: the girder modes of a layout and their one evaluator (:mod:`.modal`, with the
mode-provider protocol), the analytic simply supported span and moving-load closed forms
(:mod:`.girder`), tabulated modes and strict mode files (:mod:`.mode_file`), the beam
finite-element provider for continuous girders on bearings and piers (:mod:`.fe_beam`),
layouts of spans and ground (:mod:`.layout`), the track irregularity of the reaction
plates (:mod:`.irregularity`, its fast evaluator compiled in :mod:`.hermite`) and its fade-in
(:mod:`.taper`).  A new kind of girder is a
new mode provider next to these."""
