# One gallery person and its distance to the probe (smaller is more similar).
string person_id
float32 distance
