# An 8-class grouped rink-landmark YOLO model (each landmark annotated as a small box; the
# landmark point is the box centre). Class names are the model's, in output order; edit
# `names` to the order in your model's data.yaml. Groups: tasks.rink.LANDMARK_GROUPS.
kind: landmarks
layout: auto
input_size: [640, 640]
names: [red_line_board, blue_line_board, goal_line_board, goal_post, centre_circle, centre_dot, faceoff_dot, hash_mark]
map:
  red_line_board: red_board
  blue_line_board: blue_board
  goal_line_board: goal_board
  goal_post: goalpost
  centre_circle: centre_circle_line
  centre_dot: centre_dot
  faceoff_dot: faceoff_spot
  hash_mark: circle_point
