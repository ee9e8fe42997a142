# Helpers shared by the rules. No science here: rules call the heartsteer CLI.

HEARTSTEER = config["heartsteer"]
DEMO_SCENES = config["demo_scenes"]


def demo_outputs():
    return expand("results/demo/{scene}/{scene}.pvd", scene=DEMO_SCENES)


def scene_config(wildcards):
    return f"configs/scenes/{wildcards.scene}.yaml"
