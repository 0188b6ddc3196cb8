# The fault tests' changes to the lab: docker/tests/run.sh adds this file after
# docker/compose.yaml. The checks are about faults of the infrastructure (a router
# restarted, a network cut, a container killed), so the rigs are made forgiving of a
# loop that a busy machine starves: the pendulum's passive joint is damped fifty times
# Table 1's (d2 = 0.5 N·m·s/rad: it falls in ~0.7 s instead of ~0.15 s, and every
# session of the test is designed for that rig), and the watchdog waits 250 ms (DEVICE.md's longest) instead of
# 50 ms. Timing under load is the bench's business (docs/performance.md).
services:
  rig-a-emu:
    command: ["--udp", "0.0.0.0:9000", "--preset", "table1", "--watchdog-ms", "250",
              "--set", "d2=0.5"]
  rig-b-emu:
    command: ["--udp", "0.0.0.0:9000", "--preset", "table1", "--watchdog-ms", "250",
              "--set", "d2=0.5"]
