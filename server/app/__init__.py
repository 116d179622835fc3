"""The server as a process, around the control loop: its Zenoh bus adapter (``bus``), the
parse helper process (``parse_helper``) and the MCAP recorder (``recorder``)."""
