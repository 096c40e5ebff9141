"""mocapclean: clean the motion of deformable meshes with geometric flows in shape space.

The method is Brandt, von Tycowicz and Hildebrandt 2016, *Geometric Flows of Curves in
Shape Space for Processing Motion of Deformable Objects*. Data flows one way:
``io`` (files) -> ``energy`` -> ``reduce`` -> ``flow`` -> ``geodesic`` -> ``report``;
only ``io`` touches files.
"""

__version__ = "0.1.0"
