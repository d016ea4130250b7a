-- The service's history: estimates, alerts, rejections, advisories, detector states.
CREATE TABLE IF NOT EXISTS estimates (
    id INTEGER PRIMARY KEY,
    structure TEXT NOT NULL,
    sequence INTEGER NOT NULL,
    time TEXT NOT NULL,
    received TEXT NOT NULL,
    status TEXT NOT NULL,
    reason TEXT,
    record TEXT NOT NULL,
    payload TEXT NOT NULL,
    UNIQUE (structure, sequence, time)
);
CREATE INDEX IF NOT EXISTS estimates_by_time ON estimates (structure, time);
CREATE TABLE IF NOT EXISTS alerts (
    id INTEGER PRIMARY KEY,
    estimate_id INTEGER REFERENCES estimates (id),
    structure TEXT NOT NULL,
    element TEXT NOT NULL,
    parameter TEXT NOT NULL,
    kind TEXT NOT NULL,
    severity TEXT NOT NULL,
    state TEXT NOT NULL,
    time TEXT NOT NULL,
    sequence INTEGER NOT NULL,
    alert TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS rejected (
    id INTEGER PRIMARY KEY,
    structure TEXT,
    key TEXT NOT NULL,
    received TEXT NOT NULL,
    reason TEXT NOT NULL,
    size INTEGER NOT NULL
);
CREATE TABLE IF NOT EXISTS advisories (
    id INTEGER PRIMARY KEY,
    structure TEXT NOT NULL,
    kind TEXT NOT NULL,
    verdict TEXT,
    time TEXT,
    first_sequence INTEGER,
    last_sequence INTEGER,
    published INTEGER NOT NULL,
    advisory TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS state (
    structure TEXT PRIMARY KEY,
    detector TEXT,
    counters TEXT NOT NULL
);
