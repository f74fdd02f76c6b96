"""Controller design: redesign of the gains and observer constants by nonlinear
programming and pole placement (:mod:`.redesign`), the linear models as exact functions of
the controller constants (:mod:`.parametric`), eigenvalue functions with exact derivatives
(:mod:`.eigen`), and the mapping of the command line's redesign options onto a
specification (:mod:`.options`)."""
