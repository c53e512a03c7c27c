# Downlink latency feedback (edge-mpc, delay d3).
#
# The UAV side publishes one of these for every command it receives from the controller
# (mav_msgs/RollPitchYawrateThrust), as soon as the command arrives and before it acts on it.
# The controller computes d3 = received - command_stamp, which needs one clock on both sides
# (the same host, or chrony/PTP between the UAV and the edge node).

# header.stamp: when this feedback was published (UAV clock); header.seq: its own counter.
Header header

# header.seq of the command, copied.
uint32 command_seq

# header.stamp of the command, copied.
time command_stamp

# When the command arrived at the UAV (UAV clock).
time received
