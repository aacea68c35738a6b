"""DDAD (Toyota's Dense Depth for Automated Driving) in TRI's DGP layout.

Modules: ``poses`` (quaternion poses), ``dgp_reader`` (scene dataset, scenes, calibration,
LiDAR sweeps), ``ground_truth`` (LiDAR → camera depth as DGP builds it, self-occlusion
masks), ``camera_plane`` (the road plane of each camera from its extrinsics), ``frames``
(``iter_ddad_frames`` for evaluation scripts) and ``builder`` (the TFDS builder ``ddad``;
import it explicitly, it pulls in tensorflow_datasets).
"""
