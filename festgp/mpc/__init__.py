"""Nonlinear MPC on the physics core: problem definition, SQP-RTI (PIQP or OSQP), IPOPT reference,
delay compensation and fallbacks. Import :class:`MPCController` from
:mod:`festgp.mpc.controller`; the configuration lives in ``data/mpc/*.yaml``."""
