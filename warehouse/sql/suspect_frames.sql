-- suspect_frames: frames whose homography puts the camera somewhere the game's camera is not.
-- A fixed or panning rink camera turns and zooms about one point, so every frame's
-- homography, decomposed with square pixels and a central principal point, should give the
-- same camera centre. camera_dev_m is the distance of this frame's centre from the median centre
-- of the measured frames within ±10 s (tasks/homography/consistency.py); frames above 3 m
-- (tasks.homography.consistency.SUSPECT_DEV_M; docs/benchmarks/homography.md, Round 11) are
-- listed with their quality columns. Positions, speeds and impacts from these frames deserve a
-- look before they are used; a feed that cuts between cameras shows up here for up to 10 s
-- after each cut.
with frames_with_centre as (
    select
        season,
        game_id,
        frame,
        t_s,
        status,
        n_landmarks,
        n_inliers,
        reproj_rmse_m,
        camera_x_m,
        camera_y_m,
        camera_z_m,
        camera_dev_m
    from frames
    where camera_dev_m is not null
)

select *
from frames_with_centre
where camera_dev_m > 3.0
