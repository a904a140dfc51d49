"""Pictures for the dashboard: correspondence overlays and OCA attention curves
(``dashboard``), the paper's Fig. 7 kind of maps over OCA's steps (``oca_maps``) and what they
share with the tables' plots (:mod:`oca_bench.report.plots`): colours and the atomic PNG writer
(``style``)."""
