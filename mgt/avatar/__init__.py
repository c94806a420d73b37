"""The avatar: a reconstruction in the template topology rigged with the body model's skeleton, textured from the
photo, unposed into the rest pose, animated, and written as files that 3D tools open (docs/avatar.md).

Modules, one job each (pure functions on arrays; shapes in the docstrings):

* ``rig``: the skeleton as rigid bone poses at rest and in the fitted pose (Anny's forward kinematics);
* ``skinning``: linear blend skinning with sparse influences, forward and inverse;
* ``weights``: skinning weights per vertex (the body's; diffused over loose clothing and smoothed on the seams a
  stress test finds; at most 4 influences, merged where bones move alike);
* ``uv``: the body model's own UV layout on the template, seams split for glTF;
* ``texture``: the texture image baked from the photo (seen, mirrored, diffused, push-pull gutter);
* ``clip_texture``: one texture for a video clip (baked from several frames) and the textured sequence GLB;
* ``gltf``: the GLB container (buffer views, accessors), shared with ``mgt.inference.export``;
* ``rigged``: skinned GLB files (skeleton nodes, skin, texture, animation), written and read;
* ``obj``: textured OBJ + MTL + PNG;
* ``build``: one reconstruction -> ``Avatar`` and its files;
* ``motion``, ``bvh``, ``animate``: motions (the project's own, BVH files) driving a saved avatar.

May import ``mesh_ops``, ``mgt.body``, ``mgt.render``, ``mgt.data`` (the pose sampler, for motions), the shared
helpers and third-party packages; importing ``mgt.avatar`` loads nothing heavy.
"""
