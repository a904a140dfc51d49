# @package _global_
# recipe=matr_usac: MATR's recipe (recipe/matr.yaml) with PnP by OpenCV's USAC and a
# Levenberg-Marquardt polish, as recipe=cpu_fast; the default of scale=smoke.
defaults:
  - matr
  - _self_

recipe: matr_usac
scale:
  eval:
    pnp_method: usac          # USAC (P3P + MSAC)
    pnp_refine: true          # Levenberg-Marquardt on the inliers after the robust fit
