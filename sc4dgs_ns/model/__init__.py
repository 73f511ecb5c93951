"""The 4D model, free of nerfstudio: the deformation field and the rasterizer (gsplat on CUDA, a torch reference
on the CPU). The nerfstudio model that uses them is :mod:`sc4dgs_ns.ns.model`."""
