"""Equilibrium solvers of a chain model: damped Newton on the KKT system with continuation, and the
paper's Levenberg-Marquardt baseline (paper, Sec. IV-A, IV-C). Uses the model only through its
public contract (:class:`ccrlib.model.contract.StaticModel`)."""
