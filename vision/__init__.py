"""Camera sources, the marker tracker, calibration and the synthetic camera.

``sources`` (live capture, files, renderer) → ``tracker`` (ArUco → table-frame poses, using
``arena``, ``camera_model`` and ``table_frame``) → ``in_loop`` (the runner's camera pose source);
``calibrate`` and ``printables`` back the ``hil calibrate / markers / board`` commands;
``synthetic`` renders the simulated scene. Nothing here imports ``drivers``.
"""
