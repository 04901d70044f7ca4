"""The robot agent: one OS process per robot. PositionUpdate + Optimization (RobotTracker)
against a local replica of the shared map; registrations to the center, every pose out.

Entry point: `robot_agent.agent.run_agent(conf_json5, config, stop)`.
"""
