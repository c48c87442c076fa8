"""Verification: independent oracles for the renderer.

- ``reference.py`` — the pure-JAX reference renderer, written from ``docs/theory.md``;
- ``gradcheck.py`` — Dr.Jit images and gradients against it and finite differences;
- ``mitsuba.py`` — Mitsuba 3 scenes, the ``dvr_emission`` integrator, Monte Carlo tests;
- ``crosscheck.py`` — dvr against Mitsuba on a scene.

Nothing is imported here: import the module you need (Mitsuba loads only on demand).
"""
