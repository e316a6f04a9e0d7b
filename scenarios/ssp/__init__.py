"""The SIL rig as an SSP package (System Structure and Parameterization, SSP 1.0).

Why: a user who wants the testbed's system (plant FMU + controller FMU + connections +
parameters) in another FMI tool gets it as one file that libcosim, FMPy's ``fmpy.ssp`` and FMU
Manipulation Toolbox read, and ``toast run RIG.ssp`` runs the same file in our engine.

Modules, one concept each: ``ssd`` (SystemStructure.ssd, written and read), ``ssv`` (parameter
sets, written and read), ``schema`` (validation against the SSP 1.0 XSDs that FMPy ships),
``export`` (a scenario -> an .ssp), ``archive`` (an .ssp checked and unpacked -> a Rig),
``rig_run`` (a Rig as the engine's scenario, plant FMU and controller), ``container`` (a Rig as
one FMU through FMU Manipulation Toolbox), ``masters`` (a package under each foreign master and
reference loops of their coupling). docs/integration.md, section 5.
"""
