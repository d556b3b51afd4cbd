# The default graph (dataflow.yml) on two machines: the simulator bridge, which stands for the
# robot's sensors and arm, on machine `robot`; everything else (segmentation, projection, the
# VLM client, planning, IK, the episode executor) on machine `server`. Edges between the two
# travel over Zenoh, edges within `server` stay on iceoryx2 shared memory. See the README,
# "Running on several machines":
#
#   robot$   dataflow daemon --machine robot --listen tcp/192.168.1.10:7447
#   server$  dataflow daemon --machine server --listen tcp/192.168.1.20:7447 --connect tcp/192.168.1.10:7447
#   server$  dataflow run graphs/two-machines.yml --connect tcp/192.168.1.20:7447
#
# It prints the same trial lines as `dataflow run dataflow.yml` at the same seed (all five
# episodes; testkit/tests/it/machines.rs checks it on two network namespaces).
extends: ../dataflow.yml
deploy:
  sim: robot
  "*": server
