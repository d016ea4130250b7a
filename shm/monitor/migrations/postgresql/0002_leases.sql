-- Ownership of a structure by one fleet member: a lease with an expiry (the database's clock,
-- seconds since 1970) and a fencing token, increased at every change of owner and checked on
-- every write of the owner.
CREATE TABLE IF NOT EXISTS leases (
    structure TEXT PRIMARY KEY,
    owner TEXT NOT NULL,
    token BIGINT NOT NULL,
    expires DOUBLE PRECISION NOT NULL
);
-- Which member stored each estimate (an audit trail of the hand-overs; NULL outside a fleet).
ALTER TABLE estimates ADD COLUMN member TEXT;
