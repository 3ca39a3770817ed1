"""The shared core: the triangle mesh, geometric kernels, tolerances, the ray-casting facade,
surface distances, normals, colours, texture atlases, the room and its windows, chunking."""
