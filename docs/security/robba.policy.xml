<?xml version="1.0" encoding="UTF-8"?>
<!-- written by mcem security policy config/robba.yaml processes: every node of that run gets exactly what it uses -->
<policy version="0.2.0">
  <enclaves>
    <enclave path="/mcem_ros/learner">
      <profiles>
        <profile ns="/" node="learner">
          <topics publish="ALLOW">
            <topic>/assignments</topic>
            <topic>/policy</topic>
            <topic>/stats</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/episode</topic>
            <topic>/recorded</topic>
            <topic>/reward</topic>
            <topic>/steps</topic>
          </topics>
          <!-- every ROS 2 node: logging, parameter events, parameter and type description services -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/mcem_ros/robba_sim">
      <profiles>
        <profile ns="/" node="robba_sim">
          <topics publish="ALLOW">
            <topic>/clock</topic>
            <topic>/imu</topic>
            <topic>/joint_states</topic>
            <topic>/reward</topic>
            <topic>/state</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/command</topic>
          </topics>
          <services reply="ALLOW">
            <service>/reset</service>
          </services>
          <!-- every ROS 2 node: logging, parameter events, parameter and type description services -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/mcem_ros/controller">
      <profiles>
        <profile ns="/" node="controller">
          <topics publish="ALLOW">
            <topic>/command</topic>
            <topic>/episode</topic>
            <topic>/steps</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/estop</topic>
            <topic>/policy</topic>
            <topic>/state</topic>
          </topics>
          <services request="ALLOW">
            <service>/reset</service>
          </services>
          <!-- every ROS 2 node: logging, parameter events, parameter and type description services -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/mcem_ros/recorder">
      <profiles>
        <profile ns="/" node="recorder">
          <topics publish="ALLOW">
            <topic>/recorded</topic>
          </topics>
          <topics subscribe="ALLOW">
            <topic>/assignments</topic>
            <topic>/command</topic>
            <topic>/episode</topic>
            <topic>/imu</topic>
            <topic>/joint_states</topic>
            <topic>/policy</topic>
            <topic>/reward</topic>
            <topic>/state</topic>
            <topic>/stats</topic>
            <topic>/steps</topic>
          </topics>
          <!-- every ROS 2 node: logging, parameter events, parameter and type description services -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
    <enclave path="/mcem_ros/mcem_run">
      <profiles>
        <profile ns="/" node="mcem_run_monitor">
          <topics subscribe="ALLOW">
            <topic>/policy</topic>
            <topic>/stats</topic>
          </topics>
          <!-- every ROS 2 node: logging, parameter events, parameter and type description services -->
          <topics publish="ALLOW">
            <topic>/rosout</topic>
            <topic>/parameter_events</topic>
          </topics>
          <services reply="ALLOW">
            <service>~/describe_parameters</service>
            <service>~/get_parameter_types</service>
            <service>~/get_parameters</service>
            <service>~/get_type_description</service>
            <service>~/list_parameters</service>
            <service>~/set_parameters</service>
            <service>~/set_parameters_atomically</service>
          </services>
        </profile>
      </profiles>
    </enclave>
  </enclaves>
</policy>
