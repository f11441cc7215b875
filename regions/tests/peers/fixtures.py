"""The generators of regions/benches/common/mod.rs, bit for bit (SplitMix64, places-like graph)."""
import math

MASK = (1 << 64) - 1


class SplitMix64:
    def __init__(self, seed):
        self.s = seed & MASK

    def next_u64(self):
        self.s = (self.s + 0x9E3779B97F4A7C15) & MASK
        z = self.s
        z = ((z ^ (z >> 30)) * 0xBF58476D1CE4E5B9) & MASK
        z = ((z ^ (z >> 27)) * 0x94D049BB133111EB) & MASK
        return z ^ (z >> 31)

    def uniform(self):
        return (self.next_u64() >> 11) * (1.0 / 9007199254740992.0)

    def normal(self):
        u1 = 1.0 - self.uniform()
        u2 = self.uniform()
        return math.sqrt(-2.0 * math.log(u1)) * math.cos(2.0 * math.pi * u2)


def places_like_graph(side, room, walls, seed):
    """Returns (positions, edges [(i, j, w)], room_of)."""
    rng = SplitMix64(seed)
    pos, room_of = [], []
    nrooms_row = -(-side // room)
    for r in range(side):
        for c in range(side):
            jx = (rng.uniform() - 0.5) * 0.4
            jy = (rng.uniform() - 0.5) * 0.4
            pos.append((c + jx, r + jy))
            room_of.append((r // room) * nrooms_row + c // room)
    door = room // 2
    edges = []
    for r in range(side):
        for c in range(side):
            i = r * side + c
            for dr, dc in ((0, 1), (1, -1), (1, 0), (1, 1)):
                r2, c2 = r + dr, c + dc
                if r2 < 0 or c2 < 0 or r2 >= side or c2 >= side:
                    continue
                j = r2 * side + c2
                a, b = pos[i], pos[j]
                d2 = (a[0] - b[0]) * (a[0] - b[0]) + (a[1] - b[1]) * (a[1] - b[1])
                if d2 >= 2.25:
                    continue
                if walls and room_of[i] != room_of[j]:
                    straight = dr == 0 or dc == 0
                    at_door = (r % room == door) if dr == 0 else (c % room == door)
                    if not (straight and at_door):
                        continue
                edges.append((i, j, 1.0 / math.sqrt(d2)))
    return pos, edges, room_of


def bimodal(n0, n1, seed):
    rng = SplitMix64(seed)
    v = [rng.normal() for _ in range(n0)]
    v += [4.0 + 0.5 * rng.normal() for _ in range(n1)]
    return v
