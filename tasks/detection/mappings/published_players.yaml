# The published 5-class hockey player/referee YOLO model (Roboflow-style export, classes in
# alphabetical order as trained). Export with Ultralytics: `yolo export model=best.pt format=onnx`.
kind: persons
layout: auto          # yolov8 (1, 4+nc, N) or yolov5 (1, N, 5+nc), decided from the output shape
input_size: [640, 640]  # used only when the ONNX input shape is dynamic
names: [Goalie_Dark, Goalie_Light, Player_Dark, Player_Light, Referee]
map:
  Goalie_Dark: goalie_dark
  Goalie_Light: goalie_light
  Player_Dark: player_dark
  Player_Light: player_light
  Referee: referee
