"""The controller's parts that are not packages of their own (those are ``ik``, ``sensing``,
``safety``, ``teleop`` and the tick in ``loop``): the seam to the plant
(``robot_interface``) and the tool's pose at the measured joints (``arm_kinematics``), the
command queue into the loop and the file work before a tick (``command_api``), the Omni
stream's entry (``input_stream``), pre-planned paths (``paths``), the RCM policies
(``rcm_policy``), the force estimate's low-pass (``force_filter``) and the vessel task
(``vessel_task``). Nothing here imports the plant."""
