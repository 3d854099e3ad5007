"""Students distilled from the QSM diffusion teacher (paper section IV.B): Gaussian prior, flow, baselines.

Every student reuses the teacher's SARL encoder (weights copied from the teacher checkpoint it
was distilled from, frozen): the teacher's actions depend on the state only through that
embedding, so it is a sufficient statistic for the distribution the students imitate, and each
action encodes the state exactly once. Students differ only in the small heads on top.
"""
