"""Clinical inputs -> a scene directory: label maps, meshes, point clouds, Slicer markups, registrations.

ROS-free. Every reader returns values in the *patient frame*: RAS, millimetres (NIfTI's world frame, Slicer's
RAS); LPS files (NRRD, DICOM-derived, markups with ``coordinateSystem: LPS``, meshes stated LPS) are converted
explicitly by :data:`~.frames.LPS_TO_RAS`; a mesh or point file that states no frame is refused. A
:class:`~.frames.Registration` then maps the patient frame to the robot base frame, metres. :mod:`.build`
assembles a :class:`~..model.Scene` and the provenance record of scene.json.
"""
