# heartsteer workflow configuration.
# Every key is described (with its default) in workflow/schemas/config.schema.yaml.

# The heartsteer executable the rules call. Change it to run another installation.
heartsteer: heartsteer

# Engine demo scenes to simulate and export to ParaView (results/demo/<scene>/).
# Drop a scene here to skip it; each one's parameters are in configs/scenes/<scene>.yaml.
demo_scenes: [thin_shell, skirt, heart]
