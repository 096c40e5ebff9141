"""Geodesics and Bezier curves in shape space (Brandt et al. 2016, sections 5-7).

:mod:`~mocapclean.geodesic.subspace` builds the reduced space of a geodesic from its end shapes,
:mod:`~mocapclean.geodesic.geodesic` computes discrete geodesics with the smoothing flow, coarse to
fine in time, and :mod:`~mocapclean.geodesic.bezier` evaluates de Casteljau's algorithm with
geodesics in place of straight lines.
"""
