"""The controller's parts that are not packages of their own (those are ``ik``, ``sensing``,
``safety`` and ``teleop``): one arm's controller (``arm``, with its estimation stage in
``arm_sensing``), the seam to the plant (``robot_interface``) and the tool's pose at the
measured joints (``arm_kinematics``), the Omni stream's entry (``input_stream``),
pre-planned paths (``paths``) and their follower (``trajectory``), the RCM policies
(``rcm_policy``), the force estimate's low-pass (``force_filter``) and the vessel task
(``vessel_task``). Nothing here imports the plant, nor the loop and the app that run it."""
