"""The robot and eye model, shared by the plant and the controller: the robot's numbers
(``robot_config``), the MuJoCo model built from them (``mjcf``), the seed's kinematics in
plain numpy (``kinematics``), the registered eye (``eye``) and the configuration's range
checks (``ranges``)."""
