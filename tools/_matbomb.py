import struct, zlib, numpy as np, io, scipy.io
def write_bomb(path, n=20000, base=None):
    """A MATLAB v5 file: the variables of `base` plus a compressed n x n zero matrix 'junk'."""
    buf = io.BytesIO()
    scipy.io.savemat(buf, base or {}, do_compression=True)
    head = buf.getvalue()
    name = b"junk"
    def tag(t, n): return struct.pack("<II", t, n)
    def pad(b): return b + b"\0" * ((-len(b)) % 8)
    nbytes = n * n * 8
    sub = (tag(6, 8) + struct.pack("<II", 6, 0)            # array flags: mxDOUBLE_CLASS
           + tag(5, 8) + struct.pack("<ii", n, n)          # dimensions
           + tag(1, len(name)) + pad(name)                 # name
           + tag(9, nbytes))                               # miDOUBLE data
    total = len(sub) + nbytes
    c = zlib.compressobj(9)
    parts = [c.compress(tag(14, total) + sub)]
    zero = b"\0" * (1 << 20)
    left = nbytes
    while left:
        k = min(left, len(zero)); parts.append(c.compress(zero[:k])); left -= k
    parts.append(c.flush())
    comp = b"".join(parts)
    with open(path, "wb") as f:
        f.write(head + tag(15, len(comp)) + comp)
if __name__ == "__main__":
    rng=np.random.default_rng(0); nx=3
    d=dict(A=-np.eye(nx),B1=rng.normal(size=(nx,1)),B=rng.normal(size=(nx,1)),C1=rng.normal(size=(1,nx)),C=rng.normal(size=(1,nx)),D11=np.zeros((1,1)),D12=np.zeros((1,1)),D21=np.zeros((1,1)))
    write_bomb("/tmp/bomb2.mat", 2000, d)   # 32 MB expanded: loads
    print(scipy.io.whosmat("/tmp/bomb2.mat"))
    write_bomb("/tmp/bomb3.mat", 23000, d)  # 4.2 GB expanded
    import os; print(os.path.getsize("/tmp/bomb3.mat"))
