"""Every reader and writer: meshes (PLY, OBJ + MTL, glTF, CityJSON), the scene manifest, HDR
sky probes (Radiance .hdr, OpenEXR) and their mappings, videos."""
