# diagnostic_aggregator configuration for eha_fdd: one analyzer per actuator, holding its three
# nodes' /diagnostics tasks (status names "<node's full name>: <task>"):
#   detector: inputs   evaluator: jam   bench: timer (the simulated rig only)
#   detector: qos      evaluator: qos   (WARN naming a topic whose QoS never matches)
#
#   ros2 run diagnostic_aggregator aggregator_node --ros-args \
#     --params-file $(ros2 pkg prefix eha_fdd)/share/eha_fdd/config/diagnostic_analyzers.yaml
#   ros2 run rqt_robot_monitor rqt_robot_monitor        # the tree of /diagnostics_agg
#
# An actuator in another namespace gets a block like `left` below (its nodes' hardware_id is the
# namespace too: service.hardware_id). test/test_diagnostics.py checks that every task of the
# actuators below falls into its own block.
analyzers:
  ros__parameters:
    path: EHA jam detection
    eha:
      type: diagnostic_aggregator/GenericAnalyzer
      path: eha (root namespace)
      # expected: shown as missing (ERROR) while the node is not running
      expected: ["/detector: inputs", "/evaluator: jam"]
      name: ["/bench: timer", "/detector: qos", "/evaluator: qos"]
      timeout: 5.0
    left:
      type: diagnostic_aggregator/GenericAnalyzer
      path: left
      startswith: ["/left/"]
      timeout: 5.0
    right:
      type: diagnostic_aggregator/GenericAnalyzer
      path: right
      startswith: ["/right/"]
      timeout: 5.0
