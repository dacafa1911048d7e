"""Lip analysis of colour video (Liew's lip model), UI-free.

* :mod:`.detect`   -- face and mouth localisation.
* :mod:`.fcm`      -- colour features and spatial fuzzy c-means lip segmentation.
* :mod:`.model`    -- Liew's two-curve geometric lip model and its fitting.
* :mod:`.track`    -- the per-frame analyzer, ``analyze_video`` and the ``LipTrack`` file.
* :mod:`.evaluate` -- comparison of a track with a reference measurement.
"""
