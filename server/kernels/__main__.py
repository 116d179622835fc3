"""``python -m server.kernels``: compile the kernels into numba's cache and say how long it
took (``make``'s install step runs it, so the first start of the server does not)."""

from server.kernels import summary

if __name__ == "__main__":
    print(summary())
