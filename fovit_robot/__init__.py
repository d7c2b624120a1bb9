"""fovit_robot: foveated vision transformers wired into robot learning (AV-ALOHA tasks)."""
