"""Hypothesis strategies and the equivalence theorems for restart-trail traversal.

``properties.strategies`` generates widths, stack sizes, trees, geometry and rays;
``properties.theorems`` states the theorems as plain functions of a generated case;
``properties.profiles`` registers the ``ci``, ``dev`` and ``fuzz`` Hypothesis profiles.
"""
