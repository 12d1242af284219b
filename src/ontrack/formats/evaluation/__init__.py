"""The evaluation directory: names, columns (:mod:`.files`), reader (:mod:`.reading`)."""
