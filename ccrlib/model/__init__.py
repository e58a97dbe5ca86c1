"""The mechanics: Lie groups, strain bases, Cosserat rods in the GVS form, platform descriptions and
the chain model assembled from a description (paper, Sec. II).

Depends on nothing else in ccrlib. The model contract (what solvers, trainers and plots may use of a
model) is :class:`ccrlib.model.contract.StaticModel`.
"""
