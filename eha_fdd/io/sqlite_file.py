"""rosbag2's SQLite3 messages read straight from the database file's pages, in its timestamp index's order.

SQLite walking ``timestamp_idx`` looks each row up in the messages table's b-tree, one row at a
time: ~2 s of CPU per 10 minutes of a seven-topic 1 kHz recording, most of a replay. rosbag2 only
ever appends messages, so every leaf of that table holds consecutive row ids and a row's cell is
found by arithmetic. Here both b-trees are read with numpy, tens of thousands of cells at a time,
by the file format (https://www.sqlite.org/fileformat2.html). Only what rosbag2 writes is
followed -- its table and index, integer row ids, timestamps and topic ids, blob data held in the
cell's page; where anything else is met, ``Unread`` says after which index key, and SQLite reads
from there.
"""
from __future__ import annotations

import numpy as np

from .cdr import Buffer

MESSAGE_COLUMNS = ["id", "topic_id", "timestamp", "data"]      # rosbag2's messages table, in its order
_TABLE_LEAF, _TABLE_INTERIOR, _INDEX_LEAF, _INDEX_INTERIOR = 0x0D, 0x05, 0x0A, 0x02
_WIDTHS = np.full(256, -1, dtype=np.int64)   # serial type -> bytes of its integer, -1 if not an integer
_WIDTHS[[1, 2, 3, 4, 5, 6, 8, 9]] = [1, 2, 3, 4, 6, 8, 0, 0]    # (8, 9: the constants 0 and 1)


class Unread(Exception):
    """The pages are not as rosbag2 writes them from the index key ``after`` ((log time [ns], row id) of
    the last message read, None if none was): SQLite reads the rest.
    """

    def __init__(self, after: tuple[int, int] | None, why: str):
        super().__init__(why)
        self.after = after


def roots(db) -> tuple[int, int] | None:
    """The root pages of rosbag2's messages table and of its timestamp index (``db``: an open
    sqlite3 connection), or None where the schema is another.
    """
    if [r[1] for r in db.execute("PRAGMA table_info(messages)")] != MESSAGE_COLUMNS:
        return None
    pages = dict(db.execute("SELECT name, rootpage FROM sqlite_master WHERE tbl_name = 'messages'"))
    sql = db.execute("SELECT sql FROM sqlite_master WHERE name = 'messages'").fetchone()[0]
    if "WITHOUT ROWID" in sql.upper():
        return None
    for name in pages:   # an index of (timestamp ascending, row id) alone
        if name != "messages" and [r[1:4] for r in db.execute(f"PRAGMA index_xinfo('{name}')")] \
                == [(2, "timestamp", 0), (-1, None, 0)]:
            return pages["messages"], pages[name]
    return None


class _Bytes(Buffer):
    """Big-endian integers at any offsets of a file's bytes (uint8), each gathered at once."""

    def uint(self, pos, n: int) -> np.ndarray:
        """Unsigned ``n``-byte (1, 2, 4) integers at ``pos`` (int64)."""
        return (self.u8[pos] if n == 1 else self.views[n][pos].byteswap()).astype(np.int64)

    def little32(self, pos) -> np.ndarray:
        """The four bytes at ``pos``, the first lowest (uint32)."""
        return self.views[4][pos]

    def word(self, pos) -> np.ndarray:
        """The 8 bytes from each ``pos``, the first highest (uint64; bytes past the file's end read as 0):
        one gather for every field (at most 8 bytes) or varint byte that starts at ``pos``.
        """
        last = len(self.u8) - 8
        if not len(pos) or pos.max() <= last:
            return self.views[8][pos].byteswap()
        safe = np.minimum(pos, last)
        return self.views[8][safe].byteswap() << (8 * (pos - safe)).astype(np.uint64)

    def integers(self, pos, types, widths) -> np.ndarray:
        """Two's-complement integers of serial ``types`` (``widths``: their bytes) at ``pos``: each
        field's bytes at the top of its word, shifted down with their sign.
        """
        top = int(widths.max(initial=0))
        if top == 0:
            return (types == 9).astype(np.int64)
        word = self.word(pos).view(np.int64)
        if widths.min() == top:
            return word >> (8 * (8 - top))
        return np.where(widths == 0, types == 9, word >> (8 * (8 - np.maximum(widths, 1))))

    def varint(self, pos) -> tuple[np.ndarray, np.ndarray]:
        """Varints (1-9 bytes, big-endian, 7 bits a byte but the ninth's 8) at ``pos``, and the offsets after them."""
        word = self.word(pos)
        b = (word >> np.uint64(56)).astype(np.int64)
        value, more, end = b & 0x7F, b >= 0x80, pos + 1
        for k in range(1, 9):
            if not more.any():
                break
            b = (((word >> np.uint64(56 - 8 * k)) & np.uint64(0xFF)).astype(np.int64) if k < 8
                 else self.u8[np.where(more, pos + k, pos)].astype(np.int64))
            value = np.where(more, (value << 8) | b if k == 8 else (value << 7) | (b & 0x7F), value)
            end += more
            more &= (b >= 0x80) & (k < 8)
        return value, end


class MessagePages:
    """The messages of a rosbag2 SQLite3 file ``buf`` (its bytes, uint8), by its index's order:
    log time, ties by row id (what SQLite's ``ORDER BY timestamp, id`` gives). Unread where its
    b-trees are not as rosbag2 writes them.
    """

    def __init__(self, buf: np.ndarray, table_root: int, index_root: int):
        if len(buf) < 100 or bytes(buf[:16]) != b"SQLite format 3\0":
            raise Unread(None, "not an SQLite3 file")
        self.bytes = b = _Bytes(buf)
        size = int(buf[16]) << 8 | int(buf[17])
        self.page = 65536 if size == 1 else size
        self.usable = self.page - int(buf[20])
        self.count = len(buf) // self.page
        base, head = self._bases(self._tree(table_root, _TABLE_LEAF, _TABLE_INTERIOR))
        cells = b.uint(head + 3, 2)
        if len(base) == 1 and cells[0] == 0:     # an empty table's root
            base, head, cells = base[:0], head[:0], cells[:0]
        if np.any(cells == 0):
            raise Unread(None, "messages table: an empty leaf")
        self.leaf_base, self.leaf_pointers, self.leaf_cells = base, head + 8, cells
        self.leaf_first = self._rowids(np.zeros_like(cells))
        last = self._rowids(cells - 1)
        # rows only ever appended: each leaf holds the row ids from its first on, and the next leaf goes on
        if np.any(last - self.leaf_first != cells - 1) or np.any(last[:-1] + 1 != self.leaf_first[1:]):
            raise Unread(None, "messages table: row ids not consecutive")
        self.items = self._tree(index_root, _INDEX_LEAF, _INDEX_INTERIOR)
        leaf = self.items > 0
        self.item_cells = np.ones(len(self.items), dtype=np.int64)
        self.item_cells[leaf] = b.uint(self._bases(self.items[leaf])[1] + 3, 2)
        if int(self.item_cells.sum()) != int(cells.sum()):
            raise Unread(None, "timestamp index: not one entry per message")

    def _bases(self, pages: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Offsets of pages (numbers from 1) and of their b-tree headers (after the file header on page 1)."""
        if len(pages) and (pages.min() < 1 or pages.max() > self.count):
            raise Unread(None, "a page beyond the file")
        base = (pages - 1) * self.page
        return base, base + np.where(pages == 1, 100, 0)

    def _tree(self, root: int, leaf: int, interior: int) -> np.ndarray:
        """A b-tree in key order, a level at a time (all its leaves are at one depth): its leaf pages'
        numbers (> 0) and, in an index, where its interior cells' keys go (each after its left child's
        keys), minus their offsets; a table's interior cells hold no rows.
        """
        b = self.bytes
        items = np.array([root], dtype=np.int64)
        for _ in range(64):
            pages = items > 0
            _, heads = self._bases(items[pages])
            kind = b.u8[heads]
            if np.all(kind == leaf):
                return items
            if np.any(kind != interior):
                raise Unread(None, "a b-tree level of pages of other kinds")
            expanded = []
            heads_of = iter(heads.tolist())
            for item, is_page in zip(items.tolist(), pages.tolist()):
                if not is_page:
                    expanded.append(np.array([item]))
                    continue
                head = next(heads_of)
                cells = (item - 1) * self.page + b.uint(head + 12 + 2 * np.arange(b.uint(head + 3, 2)), 2)
                children = b.uint(cells, 4)
                if leaf == _INDEX_LEAF:    # child, key, child, key, ..., right child
                    seq = np.empty(2 * len(cells) + 1, dtype=np.int64)
                    seq[0:-1:2], seq[1::2] = children, -(cells + 4)
                else:
                    seq = np.empty(len(cells) + 1, dtype=np.int64)
                    seq[:-1] = children
                seq[-1] = b.uint(head + 8, 4)
                expanded.append(seq)
            items = np.concatenate(expanded)
        raise Unread(None, "a b-tree deeper than SQLite makes")

    def _rowids(self, k) -> np.ndarray:
        """Row ids of cell ``k`` of each table leaf."""
        b = self.bytes
        return b.varint(b.varint(self.leaf_base + b.uint(self.leaf_pointers + 2 * k, 2))[1])[0]

    def batches(self, topics: np.ndarray, entries: int):
        """(topic ids, data offsets in the file, data byte lengths) of the messages of the topics read
        (``topics``: by topic id, whether it is read), in index order, about ``entries`` index entries
        (messages of every topic) at a time; raises ``Unread`` where the pages stop being read here.
        """
        after = None
        ends = np.cumsum(self.item_cells)
        start = 0
        while start < len(self.items):
            stop = min(int(np.searchsorted(ends, (ends[start - 1] if start else 0) + entries)) + 1, len(self.items))
            try:
                times, rowids = self._keys(self.items[start:stop], self.item_cells[start:stop])
                if len(times):   # (not an empty table's root leaf)
                    if (np.any((times[1:] < times[:-1]) | ((times[1:] == times[:-1]) & (rowids[1:] <= rowids[:-1])))
                            or (after is not None and (times[0], rowids[0]) <= after)):
                        raise Unread(after, "timestamp index: keys out of order")
                    yield self._rows(rowids, times, topics)
                    after = int(times[-1]), int(rowids[-1])
            except IndexError:   # an offset beyond the file
                raise Unread(after, "an offset beyond the file") from None
            except Unread as e:
                raise Unread(after, str(e)) from None
            start = stop

    def _keys(self, items, counts) -> tuple[np.ndarray, np.ndarray]:
        """(log times, row ids) of the index entries of ``items`` (``_tree``), in order."""
        b = self.bytes
        leaf = items > 0
        base, head = self._bases(np.where(leaf, items, 1))
        first = np.cumsum(counts) - counts
        item = np.repeat(np.arange(len(items)), counts)
        k = np.arange(len(item)) - first[item]
        cells = np.where(leaf[item], base[item] + b.uint(head[item] + 8 + 2 * k, 2), -items[item])
        # payload size, then the record's header: its size (3), the serial types of timestamp and row id
        head = b.little32(cells)
        size, time_type, row_type = head & 0xFF, (head >> 16) & 0xFF, head >> 24
        tw, rw = _WIDTHS[time_type], _WIDTHS[row_type]
        if (np.any(((head >> 8) & 0xFF) != 3) or np.any((tw < 0) | (rw < 0)) or np.any(size != 3 + tw + rw)
                or size.max() > (self.usable - 12) * 64 // 255 - 23):
            raise Unread(None, "timestamp index: not (timestamp, row id) entries")
        return b.integers(cells + 4, time_type, tw), b.integers(cells + 4 + tw, row_type, rw)

    def _rows(self, rowids, times, topics) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(topic ids, data offsets, data lengths) of the rows ``rowids`` (logged at ``times``) of ``topics``."""
        b = self.bytes
        lo, hi = np.searchsorted(self.leaf_first, [rowids.min(), rowids.max()], side="right") - 1
        if lo < 0:
            raise Unread(None, "timestamp index: a row id the table does not hold")
        first = self.leaf_first[lo:hi + 1]
        if rowids[-1] - rowids[0] == len(rowids) - 1 and np.all(np.diff(rowids) == 1):
            # the index in row order (rows inserted as they were logged): the leaves' runs of rows
            runs = np.diff(np.clip(np.append(first, rowids[-1] + 1), rowids[0], None))
            leaf = np.repeat(np.arange(lo, hi + 1), runs)
        else:
            leaf = lo + np.searchsorted(first, rowids, side="right") - 1
        k = rowids - self.leaf_first[leaf]
        if np.any(k >= self.leaf_cells[leaf]):
            raise Unread(None, "timestamp index: a row id the table does not hold")
        cells = self.leaf_base[leaf] + b.uint(self.leaf_pointers[leaf] + 2 * k, 2)
        size, record = b.varint(cells)
        record += _varint_length(rowids)      # the record: after the payload size and the row id
        # its header: its size, the serial types of id (NULL: the row id), topic_id, timestamp, data (a varint)
        head = b.little32(record)
        head_size, topic_type, time_type = head & 0xFF, (head >> 16) & 0xFF, head >> 24
        data_type, end = b.varint(record + 4)
        tw, ts_w = _WIDTHS[topic_type], _WIDTHS[time_type]
        if (np.any(((head >> 8) & 0xFF) != 0) or np.any(end != record + head_size) or np.any((tw < 0) | (ts_w < 0))
                or np.any((data_type < 12) | ((data_type & 1) != 0))):
            raise Unread(None, "messages table: a row not (id, topic_id, timestamp, blob)")
        body = record + head_size
        # the cell is the index entry's row: its timestamp's last byte (one gather, not eight) is the entry's
        if np.any(b.u8[body + tw + ts_w - 1] != (times & 0xFF)) or np.any(ts_w == 0):
            raise Unread(None, "messages table: a row's timestamp is not its index entry's")
        length = (data_type - 12) >> 1
        if np.any(size != head_size + tw + ts_w + length):
            raise Unread(None, "messages table: a record not the size its cell says")
        topic = b.integers(body, topic_type, tw)
        mine = topics[np.clip(topic, 0, len(topics) - 1)] & (topic >= 0) & (topic < len(topics))
        if np.any(size[mine] > self.usable - 35):
            raise Unread(None, "messages table: a message's data on overflow pages")
        return topic[mine], (body + tw + ts_w)[mine], length[mine]


def _varint_length(values) -> np.ndarray:
    """Bytes of the varints of non-negative ``values``."""
    n = np.ones(len(values), dtype=np.int64)
    for k in range(1, 8):
        if values.max(initial=0) < 1 << 7 * k:
            break
        n += values >= 1 << 7 * k
    return np.where(values >= 1 << 56, 9, n)
