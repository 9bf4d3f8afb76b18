# The car inspection mission (mission/plan.py: load_mission). Another category is
# inspected by another file like this one: its category, its template, its sides.
# Paths are relative to this file's folder, else to config/.
category_file: categories/car.yaml
template_file: templates/car_template.yaml

# Sides in ring order: each is adjacent to the next, and the last to the first.
# The mission flies only between neighbours, through a corner waypoint (sec. 4, 6).
# Desired areas in percent of the image (sec. 7.2): wheels 10, headlights 2, mirrors 1.
# min_depth_m: the part's own Part-IBVS depth floor (else part_ibvs.min_depth_m). A mirror's keypoint
# is its housing's centre, up to 0.1 m inboard of its outer end: 0.45 m keeps >= ~0.17 m between
# the drone's sphere and the widest housing; the oracle's mirror captures come at 0.51-0.68 m.
# Headlights keep 0.35: with a reconstruction ~0.1 m short, a 0.45 floor holds the drone short of its
# capture (0.07 m short in a real-time oracle flight; captures come at 0.52-0.84 m); the forward ranger
# (control/safety.py range_ahead) keeps the sphere off the bumper a 20 deg camera centres them over.
sides:
  - name: front
    parts:
      - {name: headlight_l, area_pct: 2.0}
      - {name: headlight_r, area_pct: 2.0}
  - name: left
    parts:
      - {name: wheel_lf, area_pct: 10.0}
      - {name: wheel_lb, area_pct: 10.0}
      - {name: mirror_l, area_pct: 1.0, min_depth_m: 0.45}
  - name: back
    parts: []
    available:
      - {name: taillight_l, area_pct: 2.0}
      - {name: taillight_r, area_pct: 2.0}
  - name: right
    parts:
      - {name: wheel_rf, area_pct: 10.0}
      - {name: wheel_rb, area_pct: 10.0}
      - {name: mirror_r, area_pct: 1.0, min_depth_m: 0.45}

config:
  takeoff: {altitude_m: 2.5, altitude_tol_m: 0.3, timeout_s: 40.0}
  offboard: {timeout_s: 5.0}
  # Sec. 5.3: sideways by the first baseline; a failed initialisation retries with the next (six tries:
  # a low sports car 7 m away gave 1, 0, then 3 common keypoints, and an induction must also pass
  # min_span_m below).
  # min_keypoints 3: from straight abeam only the two wheels and the mirror of that side are seen.
  # view_b_wait_s: the CNN's left/right labelling of a side-on car flickers; wait for a frame that
  # agrees with view a (mission/plan.py StereoConfig).
  stereo: {baselines_m: [0.6, 1.0, 0.4, 0.8, 1.2, 0.6], speed_m_s: 0.3, baseline_tol_m: 0.05, settle_s: 0.8,
           min_conf: 0.5, min_keypoints: 3, view_b_wait_s: 2.0, timeout_s: 30.0}
  # refine_every_s: each keypoint re-triangulated from all its sightings once a second
  # (mission/reestimate.py): the first short-baseline stereo depth can be off by a metre.
  # hide_far_side / max_yaw_jump_deg / max_shift_m / jump_confirm_s: a CNN's far-side keypoint
  # seen from the near side turned the car 85-178 deg in re-induction (mission/induction_guard.py).
  # min_span_m: a fit's inliers must be 1 m apart horizontally, or the yaw is not pinned (mission/plan.py).
  # templates: the template library, each induction keeps the member that explains the keypoints best
  # (control/template_library.py); the sedan template alone left 6 of 384 parts of 48 random cars
  # uninspected (tall flat fronts), the library none (docs/decisions.md).
  induction: {method: similarity, min_points: 3, max_reprojection_px: 4.0, max_residual_m: 0.3, min_span_m: 1.0,
              reestimate: true, reestimate_min_baseline_m: 0.5, reestimate_min_parallax_deg: 6.0,
              refine_every_s: 1.0, refine_min_views: 3, refine_spacing_m: 0.15, refine_max_views: 60,
              refine_gain: 1.2, weight_parallax_deg: 0.0,
              hide_far_side: true, max_yaw_jump_deg: 30.0, max_shift_m: 1.0, jump_confirm_s: 2.0,
              templates: [car_template, sedan, hatchback, suv, van, pickup]}
  side_pbvs: {position_tol_m: 0.25, yaw_tol_deg: 8.0, waypoint_tol_m: 0.5, converged_frames: 5,
              ellipse_margin_m: 2.0, timeout_s: 60.0}
  side_ibvs: {enabled: true, centroid_tol_pct: 10.0, area_tol_pct: 20.0, converged_frames: 5,
              min_mask_px: 200, timeout_s: 20.0}
  # Part-IBVS converged: centroid within 5 % of the half-image, |A - A*| < 3 % A*, 5 frames running
  # (the evaluation allows 25 %; wheels approach fast and settle from above, so a loose band
  # captures them too big: with 4 % they come at ~10.3 %, with 3 % at ~10.2 % in the same mission
  # time; mean |A - A*| 0.150 % of the image with 4 %, 0.11 % with 3 % on suv_b, coupe, pickup_b).
  # min_mask_px 5: a mirror seen from its side's vantage is ~7 px at 320x240 (~27 at 640x480).
  # approach_gain_per_s 0.6: with ~0.3 s of lag a 0.8 approach overshoots a mirror by ~0.1 m
  # (coupe: closest approach 0.15 m at 0.8, 0.20 m at 0.6; wheels then settle from below, 9.9-10.0 %).
  # min_depth_m 0.35: never closer to the part's keypoint along the optical axis (mission/plan.py);
  # the oracle eval's mirror captures come at 0.24-0.5 m sphere clearance, ~0.45-0.6 m camera depth.
  part_ibvs: {enabled: true, centroid_tol_pct: 5.0, area_tol_pct: 3.0, converged_frames: 5,
              min_mask_px: 5, timeout_s: 40.0, approach_gain_per_s: 0.6, approach_min_speed_m_s: 0.1,
              relax_after_s: 25.0, relaxed_area_tol_pct: 15.0, min_depth_m: 0.35}
  # While the part's mask is missing, follow its keypoint to 1.2 m (mission/keypoint_guide.py): the CNN
  # does not segment a mirror from its side's vantage (~4 m: a few pixels, often the body's colour) but
  # its keypoint is found there (coupe: confidence 0.81). A guided frame never captures.
  # min_area_frac: inside the standoff, no approach on a mask under 10 % of A* (a CNN's few mirror pixels,
  # on which the drone creeps into the mirror).
  # max_keypoint_offset: no capture on a mask whose centroid is more than its equivalent radius from the
  # part's confident keypoint (a fragment: a CNN's 0.97 % mask of a mirror covering 3.3 % of the frame).
  part_guide: {enabled: true, min_conf: 0.5, standoff_m: 1.2, standoff_tol_m: 0.1, max_speed_m_s: 0.3,
               min_area_frac: 0.1, max_keypoint_offset: 1.0}
  capture: {hold_s: 0.5, timeout_s: 5.0}
  reverse_pbvs: {position_tol_m: 0.3, yaw_tol_deg: 10.0, waypoint_tol_m: 0.5, converged_frames: 3,
                 ellipse_margin_m: 2.0, timeout_s: 40.0}
  perception_lost: {lost_after_s: 1.5, wait_s: 2.0, retries: 1, timeout_s: 40.0}
  timeout: {hover_s: 1.0}
  abort: {low_battery_pct: 20.0, link_lost_s: 1.0, hold_s: 3.0}
  speeds: {max_xy_m_s: 1.0, max_z_m_s: 0.5, max_yaw_rate_deg_s: 30.0}
  landing: {behaviour: land}
