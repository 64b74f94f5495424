"""The planarity test of the pure-Python reference (MODEL §4.3: an explored rotation
system's faces traced, then Euler's formula), apart from the tracker's reference
(tests/reference.py), which uses it."""


def is_planar(slots):
    """MODEL §4.3, the FULL check of an explored rotation system.

    ``slots[x][s]`` is None (unexplored, a pendant stub that only keeps its place in the
    cyclic order) or the twin ``(w, t)``. Faces are the orbits of
    ``phi(x, s) = (w, succ_w(t))`` over explored half-edges, where ``(w, t)`` is the twin
    of ``(x, s)`` and ``succ_w(t)`` is the next explored slot after ``t`` in increasing
    cyclic order at ``w`` (``t`` itself if it is the only one). The map is connected, so it
    is planar iff ``V - E + F == 2``, V counting vertices with at least one explored slot.
    """
    half_edges = []
    for x in range(len(slots)):
        for s in range(len(slots[x])):
            if slots[x][s] is not None:
                half_edges.append((x, s))
    if not half_edges:
        return True

    def succ(w, t):
        d = len(slots[w])
        for i in range(1, d + 1):
            c = (t + i) % d
            if slots[w][c] is not None:
                return c
        raise AssertionError("unreachable: slot t itself is explored")

    def phi(x, s):
        w, t = slots[x][s]
        return (w, succ(w, t))

    seen = set()
    faces = 0
    for h in half_edges:
        if h in seen:
            continue
        faces += 1
        cur = h
        while cur not in seen:
            seen.add(cur)
            cur = phi(*cur)

    vertices = 0
    for x in range(len(slots)):
        if any(slot is not None for slot in slots[x]):
            vertices += 1
    edges = len(half_edges) // 2
    return vertices - edges + faces == 2


def closed_face_lengths(slots):
    """The lengths of the closed faces (docs/model.md 8.14): the faces of the explored
    rotation system none of whose corners holds an unexplored slot, traced as in
    :func:`is_planar`. A corner is the run of slots between a face's arrival at a vertex
    and its departure from it; it is open when a slot in it is unexplored."""
    seen = set()
    lengths = []
    for x in range(len(slots)):
        for s in range(len(slots[x])):
            if slots[x][s] is None or (x, s) in seen:
                continue
            length, closed, cur = 0, True, (x, s)
            while cur not in seen:
                seen.add(cur)
                length += 1
                w, t = slots[cur[0]][cur[1]]
                d = len(slots[w])
                nxt = next(c for c in ((t + i) % d for i in range(1, d + 1)) if slots[w][c])
                if nxt != (t + 1) % d:
                    closed = False  # an unexplored slot lies in the corner
                cur = (w, nxt)
            if closed:
                lengths.append(length)
    return lengths
