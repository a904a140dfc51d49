"""Raw-format readers, one module per dataset: Microsoft 7-Scenes (``seven_scenes``), TUM RGB-D
(``tum``), ScanNet as SensReader exports it (``scannet``), RGB-D Scenes v2 (``rgbd_v2``), and
2D3D-MATR's preprocessed pairs (``matr_pkl``). :mod:`oca_bench.data.frames` dispatches to them."""
