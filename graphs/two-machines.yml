# The default graph (dataflow.yml) on two machines: the simulator bridge, which stands for the
# robot's sensors and arm, on machine `robot`; everything else (segmentation, projection, the
# VLM client, planning, IK, the episode executor) on machine `server`. Edges between the two
# travel over Zenoh, edges within `server` stay on iceoryx2 shared memory. See the README,
# "Running on several machines":
#
#   robot$   dataflow daemon --machine robot --listen tcp/192.168.1.10:7447
#   server$  dataflow daemon --machine server --listen tcp/192.168.1.20:7447 --connect tcp/192.168.1.10:7447
#   server$  dataflow run graphs/two-machines.yml --connect tcp/192.168.1.10:7447 --connect tcp/192.168.1.20:7447
#
# On one episode it prints the same trial line as `dataflow run dataflow.yml` at the same seed
# (testkit/tests/it/machines.rs checks it on two network namespaces); over several episodes a
# trial can differ, as inputs from two machines may reach a node in another order at an
# episode boundary (a known runtime ordering issue, not yet fixed).
extends: ../dataflow.yml
deploy:
  sim: robot
  "*": server
