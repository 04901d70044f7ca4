"""How mrmap is launched: the `mrmap` command, process orchestration, deployments.

Nothing imports deploy.
"""
